//! Protocol framing, mirrored by `bridge_py/fomo_bridge/wire.py`: frame 0 is a UTF-8 JSON header,
//! frames 1.. are raw little-endian blobs described in order by `header.blobs`.

use bytes::Bytes;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use zeromq::ZmqMessage;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    Uint8,
    Float32,
    Float64,
}

impl DType {
    pub fn size(self) -> usize {
        match self {
            DType::Uint8 => 1,
            DType::Float32 => 4,
            DType::Float64 => 8,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct BlobDesc {
    name: String,
    dtype: DType,
    shape: Vec<usize>,
}

#[derive(Debug, Clone)]
pub struct Blob {
    pub name: String,
    pub dtype: DType,
    pub shape: Vec<usize>,
    pub data: Bytes,
}

impl Blob {
    pub fn f64s(name: &str, shape: Vec<usize>, values: &[f64]) -> Self {
        let mut data = Vec::with_capacity(values.len() * 8);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Blob { name: name.to_string(), dtype: DType::Float64, shape, data: data.into() }
    }

    pub fn u8s(name: &str, shape: Vec<usize>, values: &[u8]) -> Self {
        Blob { name: name.to_string(), dtype: DType::Uint8, shape, data: Bytes::copy_from_slice(values) }
    }

    pub fn to_f64s(&self) -> Result<Vec<f64>, WireError> {
        match self.dtype {
            DType::Float64 => Ok(self.data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()),
            DType::Float32 => Ok(self.data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()),
            DType::Uint8 => Err(WireError(format!("blob {} is uint8, expected floats", self.name))),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("malformed protocol message: {0}")]
pub struct WireError(pub String);

#[derive(Debug, Clone, Default)]
pub struct Message {
    pub header: Map<String, Value>,
    pub blobs: Vec<Blob>,
}

impl Message {
    pub fn new(kind: &str) -> Self {
        let mut header = Map::new();
        header.insert("type".into(), Value::String(kind.into()));
        Message { header, blobs: Vec::new() }
    }

    pub fn with(mut self, key: &str, value: impl Into<Value>) -> Self {
        self.header.insert(key.into(), value.into());
        self
    }

    pub fn kind(&self) -> &str {
        self.header.get("type").and_then(Value::as_str).unwrap_or("")
    }

    #[cfg(test)]
    pub fn blob(&self, name: &str) -> Option<&Blob> {
        self.blobs.iter().find(|b| b.name == name)
    }

    pub fn encode(&self) -> ZmqMessage {
        let mut header = self.header.clone();
        let descs: Vec<BlobDesc> =
            self.blobs.iter().map(|b| BlobDesc { name: b.name.clone(), dtype: b.dtype, shape: b.shape.clone() }).collect();
        header.insert("blobs".into(), serde_json::to_value(descs).expect("blob descriptors serialize"));
        let head = Bytes::from(serde_json::to_vec(&Value::Object(header)).expect("header serializes"));
        let mut msg = ZmqMessage::from(head);
        for b in &self.blobs {
            msg.push_back(b.data.clone());
        }
        msg
    }

    pub fn decode(msg: ZmqMessage) -> Result<Self, WireError> {
        let frames: Vec<Bytes> = msg.into_vec();
        let (head, rest) = frames.split_first().ok_or_else(|| WireError("empty message".into()))?;
        let mut header = match serde_json::from_slice::<Value>(head) {
            Ok(Value::Object(m)) => m,
            Ok(_) => return Err(WireError("header is not a JSON object".into())),
            Err(e) => return Err(WireError(format!("header is not JSON: {e}"))),
        };
        let descs: Vec<BlobDesc> = match header.remove("blobs") {
            None => Vec::new(),
            Some(v) => serde_json::from_value(v).map_err(|e| WireError(format!("bad blob descriptors: {e}")))?,
        };
        if descs.len() != rest.len() {
            return Err(WireError(format!("header describes {} blobs but {} frames follow", descs.len(), rest.len())));
        }
        let mut blobs = Vec::with_capacity(descs.len());
        for (d, data) in descs.into_iter().zip(rest.iter()) {
            let expected = d.shape.iter().product::<usize>() * d.dtype.size();
            if expected != data.len() {
                return Err(WireError(format!(
                    "blob {} has {} bytes, shape {:?} of {:?} needs {expected}",
                    d.name,
                    data.len(),
                    d.shape,
                    d.dtype
                )));
            }
            blobs.push(Blob { name: d.name, dtype: d.dtype, shape: d.shape, data: data.clone() });
        }
        Ok(Message { header, blobs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_header_and_blobs() {
        let mut m = Message::new("step").with("id", 3);
        m.blobs.push(Blob::f64s("actions", vec![2, 7], &[0.5; 14]));
        let back = Message::decode(m.encode()).unwrap();
        assert_eq!(back.kind(), "step");
        assert_eq!(back.header["id"], 3);
        let b = back.blob("actions").unwrap();
        assert_eq!(b.shape, vec![2, 7]);
        assert_eq!(b.to_f64s().unwrap(), vec![0.5; 14]);
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let mut m = Message::new("x");
        m.blobs.push(Blob { name: "img".into(), dtype: DType::Uint8, shape: vec![2, 2, 3], data: Bytes::from(vec![0u8; 5]) });
        let err = Message::decode(m.encode()).unwrap_err().to_string();
        assert!(err.contains("needs 12"), "{err}");
    }
}
