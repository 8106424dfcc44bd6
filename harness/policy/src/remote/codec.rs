//! msgpack values and the three numpy array encodings the field's policy servers use.
//!
//! - openpi / StarVLA (`openpi_client.msgpack_numpy`): an array is a map with **byte-string** keys
//!   `__ndarray__: true, data: <raw bytes>, dtype: <numpy dtype.str>, shape: [..]`.
//! - GR00T today (`gr00t.policy.server_client.MsgSerializer` on the PyPI `msgpack-numpy` package): a
//!   map with byte-string keys `nd: true, type: <dtype.str>, kind: b"", shape: [..], data: <raw bytes>`.
//! - GR00T before (the same serializer until early 2026): a map with string keys
//!   `__ndarray_class__: true, as_npy: <the bytes of np.save(arr)>`.
//!
//! Decoding never panics on malformed input: every shape, length and type is checked.

use anyhow::{anyhow, bail, Context, Result};
use rmpv::Value;

/// A numpy array on the wire: dtype as numpy's `dtype.str` (`|u1`, `<f4`, `<f8`, ...), C order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl NdArray {
    pub fn u8(shape: Vec<usize>, data: Vec<u8>) -> Self {
        NdArray { dtype: "|u1".into(), shape, data }
    }

    pub fn f64(shape: Vec<usize>, values: &[f64]) -> Self {
        NdArray { dtype: "<f8".into(), shape, data: values.iter().flat_map(|v| v.to_le_bytes()).collect() }
    }

    pub fn f32(shape: Vec<usize>, values: &[f32]) -> Self {
        NdArray { dtype: "<f4".into(), shape, data: values.iter().flat_map(|v| v.to_le_bytes()).collect() }
    }

    fn item_size(dtype: &str) -> Result<usize> {
        let size = dtype.get(2..).and_then(|s| s.parse::<usize>().ok()).ok_or_else(|| anyhow!("unsupported dtype {dtype:?}"))?;
        Ok(size)
    }

    fn check(&self) -> Result<()> {
        let n =
            self.shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).ok_or_else(|| anyhow!("shape {:?} overflows", self.shape))?;
        let want = n.checked_mul(Self::item_size(&self.dtype)?).ok_or_else(|| anyhow!("shape {:?} overflows", self.shape))?;
        if want != self.data.len() {
            bail!("array of dtype {} and shape {:?} needs {want} bytes, got {}", self.dtype, self.shape, self.data.len());
        }
        Ok(())
    }

    /// The values as f64, for the numeric dtypes a policy may answer with.
    pub fn to_f64(&self) -> Result<Vec<f64>> {
        self.check()?;
        let vals: Vec<f64> = match self.dtype.as_str() {
            "<f8" => self.data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect(),
            "<f4" => self.data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            "<f2" => self.data.chunks_exact(2).map(|c| half_to_f64(u16::from_le_bytes([c[0], c[1]]))).collect(),
            "<i8" => self.data.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            "<i4" => self.data.chunks_exact(4).map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            "|u1" => self.data.iter().map(|&v| v as f64).collect(),
            other => bail!("cannot read an action array of dtype {other:?}"),
        };
        Ok(vals)
    }
}

fn half_to_f64(h: u16) -> f64 {
    let sign = if h >> 15 == 1 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 => {
            if frac == 0.0 {
                f64::INFINITY
            } else {
                f64::NAN
            }
        }
        e => (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// Looks a key up in a msgpack map, whether the key was sent as a string or as bytes.
pub fn get<'a>(map: &'a Value, key: &str) -> Option<&'a Value> {
    map.as_map()?.iter().find_map(|(k, v)| {
        let matches = match k {
            Value::String(s) => s.as_str() == Some(key),
            Value::Binary(b) => b.as_slice() == key.as_bytes(),
            _ => false,
        };
        matches.then_some(v)
    })
}

pub fn str_map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(entries.into_iter().map(|(k, v)| (Value::from(k), v)).collect())
}

pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, value).expect("writing to a Vec cannot fail");
    out
}

/// Nesting deeper than this is refused rather than recursed into.
const MAX_DEPTH: usize = 64;

pub fn decode(bytes: &[u8]) -> Result<Value> {
    let mut cursor = bytes;
    let value = rmpv::decode::read_value_with_max_depth(&mut cursor, MAX_DEPTH).context("malformed msgpack")?;
    if !cursor.is_empty() {
        bail!("malformed msgpack: {} trailing bytes", cursor.len());
    }
    Ok(value)
}

pub mod openpi {
    //! `openpi_client.msgpack_numpy`.
    use super::*;

    pub fn encode_array(a: &NdArray) -> Value {
        let key = |k: &str| Value::Binary(k.as_bytes().to_vec());
        Value::Map(vec![
            (key("__ndarray__"), Value::Boolean(true)),
            (key("data"), Value::Binary(a.data.clone())),
            (key("dtype"), Value::from(a.dtype.as_str())),
            (key("shape"), Value::Array(a.shape.iter().map(|&d| Value::from(d as u64)).collect())),
        ])
    }

    pub fn decode_array(v: &Value) -> Result<NdArray> {
        if get(v, "__ndarray__").and_then(Value::as_bool) != Some(true) {
            bail!("expected a numpy array (a map with __ndarray__), got {}", describe(v));
        }
        let data = get(v, "data").and_then(bytes_of).ok_or_else(|| anyhow!("numpy array without `data` bytes"))?.to_vec();
        let dtype = get(v, "dtype").and_then(text_of).ok_or_else(|| anyhow!("numpy array without a `dtype` string"))?.to_string();
        let shape = shape_of(get(v, "shape").ok_or_else(|| anyhow!("numpy array without `shape`"))?)?;
        let a = NdArray { dtype, shape, data };
        a.check()?;
        Ok(a)
    }
}

pub mod msgpack_numpy {
    //! The PyPI `msgpack-numpy` package's `encode` / `decode` (what GR00T's serializer calls now).
    use super::*;

    pub fn encode_array(a: &NdArray) -> Value {
        let key = |k: &str| Value::Binary(k.as_bytes().to_vec());
        Value::Map(vec![
            (key("nd"), Value::Boolean(true)),
            (key("type"), Value::from(a.dtype.as_str())),
            // `kind` is empty for plain dtypes; b"V" / b"O" (structured, pickled objects) are refused.
            (key("kind"), Value::Binary(Vec::new())),
            (key("shape"), Value::Array(a.shape.iter().map(|&d| Value::from(d as u64)).collect())),
            (key("data"), Value::Binary(a.data.clone())),
        ])
    }

    pub fn decode_array(v: &Value) -> Result<NdArray> {
        if get(v, "nd").and_then(Value::as_bool) != Some(true) {
            bail!("expected a numpy array (a map with nd), got {}", describe(v));
        }
        if let Some(kind) = get(v, "kind").and_then(bytes_of).filter(|k| !k.is_empty()) {
            bail!("numpy arrays of kind {:?} (structured or pickled) are not accepted", String::from_utf8_lossy(kind));
        }
        let dtype = get(v, "type").and_then(text_of).ok_or_else(|| anyhow!("numpy array without a `type` string"))?.to_string();
        let shape = shape_of(get(v, "shape").ok_or_else(|| anyhow!("numpy array without `shape`"))?)?;
        let data = get(v, "data").and_then(bytes_of).ok_or_else(|| anyhow!("numpy array without `data` bytes"))?.to_vec();
        let a = NdArray { dtype, shape, data };
        a.check()?;
        Ok(a)
    }
}

/// Reads an array in whichever of the three encodings it arrived.
pub fn decode_any_array(v: &Value) -> Result<NdArray> {
    if get(v, "__ndarray__").is_some() {
        openpi::decode_array(v)
    } else if get(v, "nd").is_some() {
        msgpack_numpy::decode_array(v)
    } else if get(v, "__ndarray_class__").is_some() {
        npy::decode_array(v)
    } else {
        bail!("expected a numpy array, got {}", describe(v))
    }
}

pub mod npy {
    //! GR00T's serializer before msgpack-numpy: arrays travel as `.npy` files.
    use super::*;

    pub fn encode_array(a: &NdArray) -> Value {
        str_map(vec![("__ndarray_class__", Value::Boolean(true)), ("as_npy", Value::Binary(npy_bytes(a)))])
    }

    pub fn decode_array(v: &Value) -> Result<NdArray> {
        if get(v, "__ndarray_class__").and_then(Value::as_bool) != Some(true) {
            bail!("expected a numpy array (a map with __ndarray_class__), got {}", describe(v));
        }
        let npy = get(v, "as_npy").and_then(bytes_of).ok_or_else(|| anyhow!("numpy array without `as_npy` bytes"))?;
        parse_npy(npy)
    }

    /// `np.save` layout, version 1.0: magic, version, u16 header length, a Python dict literal padded
    /// with spaces and a newline so the data starts on a 64-byte boundary.
    pub fn npy_bytes(a: &NdArray) -> Vec<u8> {
        let shape = match a.shape.len() {
            1 => format!("({},)", a.shape[0]),
            _ => format!("({})", a.shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", a.dtype);
        // numpy pads with 64 - (len % 64) spaces: a full 64 when already aligned.
        let unpadded = 10 + header.len() + 1;
        header.push_str(&" ".repeat(64 - unpadded % 64));
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&a.data);
        out
    }

    pub fn parse_npy(b: &[u8]) -> Result<NdArray> {
        if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
            bail!("not an .npy payload");
        }
        let (hlen, start): (usize, usize) = match b[6] {
            1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
            2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
            v => bail!("unsupported .npy version {v}"),
        };
        let end = start.checked_add(hlen).filter(|&e| e <= b.len()).ok_or_else(|| anyhow!(".npy header runs past the payload"))?;
        let header = std::str::from_utf8(&b[start..end]).context(".npy header is not text")?;
        let field = |name: &str| -> Result<&str> {
            let at = header.find(&format!("'{name}'")).ok_or_else(|| anyhow!(".npy header lacks {name}"))?;
            Ok(header[at + name.len() + 2..].trim_start().trim_start_matches(':').trim_start())
        };
        let descr = field("descr")?;
        let descr = descr.strip_prefix('\'').and_then(|s| s.split('\'').next()).ok_or_else(|| anyhow!("bad .npy descr"))?;
        if field("fortran_order")?.starts_with("True") {
            bail!(".npy payload is in Fortran order");
        }
        let shape_text = field("shape")?;
        let inner = shape_text.strip_prefix('(').and_then(|s| s.split_once(')')).map(|(inner, _)| inner);
        let shape = inner
            .ok_or_else(|| anyhow!("bad .npy shape"))?
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<usize>().map_err(|_| anyhow!("bad .npy shape entry {s:?}")))
            .collect::<Result<Vec<_>>>()?;
        let a = NdArray { dtype: descr.to_string(), shape, data: b[end..].to_vec() };
        a.check()?;
        Ok(a)
    }
}

fn bytes_of(v: &Value) -> Option<&[u8]> {
    match v {
        Value::Binary(b) => Some(b),
        _ => None,
    }
}

fn text_of(v: &Value) -> Option<&str> {
    match v {
        Value::String(s) => s.as_str(),
        Value::Binary(b) => std::str::from_utf8(b).ok(),
        _ => None,
    }
}

fn shape_of(v: &Value) -> Result<Vec<usize>> {
    v.as_array()
        .ok_or_else(|| anyhow!("array shape is not a list"))?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize).ok_or_else(|| anyhow!("array shape holds a non-integer")))
        .collect()
}

pub fn describe(v: &Value) -> String {
    let mut s = v.to_string();
    if s.len() > 120 {
        s.truncate(117);
        s.push_str("...");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn openpi_array_round_trip() {
        let data: Vec<u8> = [1.0f32, -2.0, 0.5, 0.0, 3.0, 4.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = NdArray { dtype: "<f4".into(), shape: vec![2, 3], data };
        let back = openpi::decode_array(&decode(&encode(&openpi::encode_array(&a))).unwrap()).unwrap();
        assert_eq!(back, a);
        assert_eq!(back.to_f64().unwrap(), vec![1.0, -2.0, 0.5, 0.0, 3.0, 4.0]);
    }

    #[test]
    fn npy_round_trip_and_alignment() {
        let a = NdArray::u8(vec![1, 2, 2, 3], (0..12).collect());
        let npy = npy::npy_bytes(&a);
        assert_eq!((npy.len() - 12) % 64, 0);
        assert_eq!(npy::parse_npy(&npy).unwrap(), a);
        let v = NdArray::f64(vec![3], &[1.0, 2.0, 3.0]);
        assert_eq!(npy::parse_npy(&npy::npy_bytes(&v)).unwrap(), v);
    }

    #[test]
    fn msgpack_numpy_round_trip_and_refusals() {
        let a = NdArray::f32(vec![1, 2], &[0.5, -1.0]);
        let v = msgpack_numpy::encode_array(&a);
        assert_eq!(decode_any_array(&decode(&encode(&v)).unwrap()).unwrap(), a);
        let pickled = Value::Map(vec![
            (Value::Binary(b"nd".to_vec()), Value::Boolean(true)),
            (Value::Binary(b"kind".to_vec()), Value::Binary(b"O".to_vec())),
            (Value::Binary(b"data".to_vec()), Value::Binary(b"cos\nsystem".to_vec())),
        ]);
        assert!(msgpack_numpy::decode_array(&pickled).unwrap_err().to_string().contains("pickled"));
    }

    #[test]
    fn inconsistent_arrays_are_errors() {
        let bad = NdArray { dtype: "<f4".into(), shape: vec![3], data: vec![0; 8] };
        assert!(openpi::decode_array(&openpi::encode_array(&bad)).unwrap_err().to_string().contains("needs 12 bytes"));
        let huge = NdArray { dtype: "<f8".into(), shape: vec![usize::MAX, 4], data: vec![] };
        assert!(openpi::decode_array(&openpi::encode_array(&huge)).is_err());
        assert!(decode(&[0x91]).is_err());
    }

    #[test]
    fn half_floats() {
        assert_eq!(half_to_f64(0x3c00), 1.0);
        assert_eq!(half_to_f64(0xc000), -2.0);
        assert!(half_to_f64(0x7e00).is_nan());
    }
}
