//! Just enough protobuf to write `foxglove.RawImage` messages and the FileDescriptorSet that MCAP
//! readers (Foxglove, `mcap-protobuf-support`) decode them with. Field numbers follow Foxglove's
//! RawImage.proto and google/protobuf/descriptor.proto.

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u32, wire: u8) {
    varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn bytes(out: &mut Vec<u8>, field: u32, data: &[u8]) {
    key(out, field, 2);
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

fn uint(out: &mut Vec<u8>, field: u32, v: u64) {
    key(out, field, 0);
    varint(out, v);
}

fn fixed32(out: &mut Vec<u8>, field: u32, v: u32) {
    key(out, field, 5);
    out.extend_from_slice(&v.to_le_bytes());
}

/// `foxglove.RawImage` with an `rgb8` image; `time_ns` is the message time.
pub fn raw_image(time_ns: u64, frame_id: &str, width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut ts = Vec::new();
    uint(&mut ts, 1, time_ns / 1_000_000_000);
    uint(&mut ts, 2, time_ns % 1_000_000_000);
    let mut m = Vec::with_capacity(rgb.len() + 64);
    bytes(&mut m, 1, &ts);
    fixed32(&mut m, 2, width);
    fixed32(&mut m, 3, height);
    bytes(&mut m, 4, b"rgb8");
    fixed32(&mut m, 5, width * 3);
    bytes(&mut m, 6, rgb);
    bytes(&mut m, 7, frame_id.as_bytes());
    m
}

// descriptor.proto: FieldDescriptorProto.Type and .Label values.
const TYPE_INT64: u64 = 3;
const TYPE_INT32: u64 = 5;
const TYPE_FIXED32: u64 = 7;
const TYPE_STRING: u64 = 9;
const TYPE_MESSAGE: u64 = 11;
const TYPE_BYTES: u64 = 12;
const LABEL_OPTIONAL: u64 = 1;

fn field(name: &str, number: u64, ty: u64, type_name: Option<&str>) -> Vec<u8> {
    let mut f = Vec::new();
    bytes(&mut f, 1, name.as_bytes());
    uint(&mut f, 3, number);
    uint(&mut f, 4, LABEL_OPTIONAL);
    uint(&mut f, 5, ty);
    if let Some(t) = type_name {
        bytes(&mut f, 6, t.as_bytes());
    }
    f
}

fn file(name: &str, package: &str, deps: &[&str], message: &str, fields: &[Vec<u8>]) -> Vec<u8> {
    let mut msg = Vec::new();
    bytes(&mut msg, 1, message.as_bytes());
    for f in fields {
        bytes(&mut msg, 2, f);
    }
    let mut fd = Vec::new();
    bytes(&mut fd, 1, name.as_bytes());
    bytes(&mut fd, 2, package.as_bytes());
    for d in deps {
        bytes(&mut fd, 3, d.as_bytes());
    }
    bytes(&mut fd, 4, &msg);
    bytes(&mut fd, 12, b"proto3");
    fd
}

/// The FileDescriptorSet of `foxglove.RawImage` (with google.protobuf.Timestamp), as MCAP's
/// protobuf schema data.
pub fn raw_image_descriptor_set() -> Vec<u8> {
    let timestamp = file(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        "Timestamp",
        &[field("seconds", 1, TYPE_INT64, None), field("nanos", 2, TYPE_INT32, None)],
    );
    let raw = file(
        "foxglove/RawImage.proto",
        "foxglove",
        &["google/protobuf/timestamp.proto"],
        "RawImage",
        &[
            field("timestamp", 1, TYPE_MESSAGE, Some(".google.protobuf.Timestamp")),
            field("width", 2, TYPE_FIXED32, None),
            field("height", 3, TYPE_FIXED32, None),
            field("encoding", 4, TYPE_STRING, None),
            field("step", 5, TYPE_FIXED32, None),
            field("data", 6, TYPE_BYTES, None),
            field("frame_id", 7, TYPE_STRING, None),
        ],
    );
    let mut set = Vec::new();
    bytes(&mut set, 1, &timestamp);
    bytes(&mut set, 1, &raw);
    set
}
