//! Just enough protobuf to write `foxglove.RawImage`, `foxglove.CompressedImage` and
//! `foxglove.ImageAnnotations` messages and
//! the FileDescriptorSets that MCAP readers (Foxglove, `mcap-protobuf-support`) decode them with.
//! Field numbers follow Foxglove's RawImage.proto, ImageAnnotations.proto (and the messages it
//! uses) and google/protobuf/descriptor.proto.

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

fn double(out: &mut Vec<u8>, field: u32, v: f64) {
    key(out, field, 1);
    out.extend_from_slice(&v.to_le_bytes());
}

fn timestamp(time_ns: u64) -> Vec<u8> {
    let mut ts = Vec::new();
    uint(&mut ts, 1, time_ns / 1_000_000_000);
    uint(&mut ts, 2, time_ns % 1_000_000_000);
    ts
}

/// `foxglove.RawImage` with an `rgb8` image; `time_ns` is the message time.
pub fn raw_image(time_ns: u64, frame_id: &str, width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(rgb.len() + 64);
    bytes(&mut m, 1, &timestamp(time_ns));
    fixed32(&mut m, 2, width);
    fixed32(&mut m, 3, height);
    bytes(&mut m, 4, b"rgb8");
    fixed32(&mut m, 5, width * 3);
    bytes(&mut m, 6, rgb);
    bytes(&mut m, 7, frame_id.as_bytes());
    m
}

/// `foxglove.CompressedImage`: `data` in `format` (`jpeg`, `png`, ...); `time_ns` is the message time.
pub fn compressed_image(time_ns: u64, frame_id: &str, format: &str, data: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(data.len() + 64);
    bytes(&mut m, 1, &timestamp(time_ns));
    bytes(&mut m, 2, data);
    bytes(&mut m, 3, format.as_bytes());
    bytes(&mut m, 4, frame_id.as_bytes());
    m
}

/// `foxglove.PointsAnnotation.Type`.
#[derive(Clone, Copy)]
pub enum PointsType {
    Points = 1,
    LineStrip = 3,
}

/// One `foxglove.PointsAnnotation`: pixel points, per-point (POINTS) or per-segment (LINE_STRIP)
/// RGBA colours in 0..1.
pub struct Points {
    pub kind: PointsType,
    pub points: Vec<(f64, f64)>,
    pub colors: Vec<[f64; 4]>,
    pub thickness: f64,
}

fn color(c: &[f64; 4]) -> Vec<u8> {
    let mut m = Vec::new();
    for (i, v) in c.iter().enumerate() {
        double(&mut m, i as u32 + 1, *v);
    }
    m
}

/// `foxglove.ImageAnnotations` holding points annotations only.
pub fn image_annotations(time_ns: u64, annotations: &[Points]) -> Vec<u8> {
    let ts = timestamp(time_ns);
    let mut m = Vec::new();
    for a in annotations {
        let mut p = Vec::new();
        bytes(&mut p, 1, &ts);
        uint(&mut p, 2, a.kind as u64);
        for &(x, y) in &a.points {
            let mut pt = Vec::new();
            double(&mut pt, 1, x);
            double(&mut pt, 2, y);
            bytes(&mut p, 3, &pt);
        }
        if let Some(c) = a.colors.first() {
            bytes(&mut p, 4, &color(c));
        }
        for c in &a.colors {
            bytes(&mut p, 5, &color(c));
        }
        double(&mut p, 7, a.thickness);
        bytes(&mut m, 2, &p);
    }
    m
}

// descriptor.proto: FieldDescriptorProto.Type and .Label values.
const TYPE_DOUBLE: u64 = 1;
const TYPE_INT64: u64 = 3;
const TYPE_INT32: u64 = 5;
const TYPE_FIXED32: u64 = 7;
const TYPE_STRING: u64 = 9;
const TYPE_MESSAGE: u64 = 11;
const TYPE_BYTES: u64 = 12;
const TYPE_ENUM: u64 = 14;
const LABEL_OPTIONAL: u64 = 1;
const LABEL_REPEATED: u64 = 3;

fn field_with(name: &str, number: u64, label: u64, ty: u64, type_name: Option<&str>) -> Vec<u8> {
    let mut f = Vec::new();
    bytes(&mut f, 1, name.as_bytes());
    uint(&mut f, 3, number);
    uint(&mut f, 4, label);
    uint(&mut f, 5, ty);
    if let Some(t) = type_name {
        bytes(&mut f, 6, t.as_bytes());
    }
    f
}

fn field(name: &str, number: u64, ty: u64, type_name: Option<&str>) -> Vec<u8> {
    field_with(name, number, LABEL_OPTIONAL, ty, type_name)
}

fn repeated(name: &str, number: u64, type_name: &str) -> Vec<u8> {
    field_with(name, number, LABEL_REPEATED, TYPE_MESSAGE, Some(type_name))
}

/// A DescriptorProto; `enums`: nested (name, [(value name, number)]).
fn message(name: &str, fields: &[Vec<u8>], enums: &[(&str, &[(&str, u64)])]) -> Vec<u8> {
    let mut msg = Vec::new();
    bytes(&mut msg, 1, name.as_bytes());
    for f in fields {
        bytes(&mut msg, 2, f);
    }
    for (ename, values) in enums {
        let mut e = Vec::new();
        bytes(&mut e, 1, ename.as_bytes());
        for (vname, number) in *values {
            let mut v = Vec::new();
            bytes(&mut v, 1, vname.as_bytes());
            uint(&mut v, 2, *number);
            bytes(&mut e, 2, &v);
        }
        bytes(&mut msg, 4, &e);
    }
    msg
}

fn file_of(name: &str, package: &str, deps: &[&str], messages: &[Vec<u8>]) -> Vec<u8> {
    let mut fd = Vec::new();
    bytes(&mut fd, 1, name.as_bytes());
    bytes(&mut fd, 2, package.as_bytes());
    for d in deps {
        bytes(&mut fd, 3, d.as_bytes());
    }
    for m in messages {
        bytes(&mut fd, 4, m);
    }
    bytes(&mut fd, 12, b"proto3");
    fd
}

fn file(name: &str, package: &str, deps: &[&str], msg: &str, fields: &[Vec<u8>]) -> Vec<u8> {
    file_of(name, package, deps, &[message(msg, fields, &[])])
}

fn timestamp_file() -> Vec<u8> {
    file(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        "Timestamp",
        &[field("seconds", 1, TYPE_INT64, None), field("nanos", 2, TYPE_INT32, None)],
    )
}

/// The FileDescriptorSet of one `foxglove.NAME` message whose only dependency is
/// google.protobuf.Timestamp, as MCAP's protobuf schema data.
fn with_timestamp(name: &str, fields: &[Vec<u8>]) -> Vec<u8> {
    let message = file(&format!("foxglove/{name}.proto"), "foxglove", &["google/protobuf/timestamp.proto"], name, fields);
    let mut set = Vec::new();
    bytes(&mut set, 1, &timestamp_file());
    bytes(&mut set, 1, &message);
    set
}

/// The FileDescriptorSet of `foxglove.RawImage`.
pub fn raw_image_descriptor_set() -> Vec<u8> {
    with_timestamp(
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
    )
}

/// The FileDescriptorSet of `foxglove.CompressedImage`.
pub fn compressed_image_descriptor_set() -> Vec<u8> {
    with_timestamp(
        "CompressedImage",
        &[
            field("timestamp", 1, TYPE_MESSAGE, Some(".google.protobuf.Timestamp")),
            field("frame_id", 4, TYPE_STRING, None),
            field("data", 2, TYPE_BYTES, None),
            field("format", 3, TYPE_STRING, None),
        ],
    )
}

/// The FileDescriptorSet of `foxglove.ImageAnnotations` and the messages it uses (Timestamp,
/// Point2, Color, CircleAnnotation, PointsAnnotation, TextAnnotation; their metadata fields left out).
pub fn image_annotations_descriptor_set() -> Vec<u8> {
    let ts = Some(".google.protobuf.Timestamp");
    let (point, col) = (Some(".foxglove.Point2"), Some(".foxglove.Color"));
    let messages = [
        message("Point2", &[field("x", 1, TYPE_DOUBLE, None), field("y", 2, TYPE_DOUBLE, None)], &[]),
        message(
            "Color",
            &[
                field("r", 1, TYPE_DOUBLE, None),
                field("g", 2, TYPE_DOUBLE, None),
                field("b", 3, TYPE_DOUBLE, None),
                field("a", 4, TYPE_DOUBLE, None),
            ],
            &[],
        ),
        message(
            "CircleAnnotation",
            &[
                field("timestamp", 1, TYPE_MESSAGE, ts),
                field("position", 2, TYPE_MESSAGE, point),
                field("diameter", 3, TYPE_DOUBLE, None),
                field("thickness", 4, TYPE_DOUBLE, None),
                field("fill_color", 5, TYPE_MESSAGE, col),
                field("outline_color", 6, TYPE_MESSAGE, col),
            ],
            &[],
        ),
        message(
            "PointsAnnotation",
            &[
                field("timestamp", 1, TYPE_MESSAGE, ts),
                field("type", 2, TYPE_ENUM, Some(".foxglove.PointsAnnotation.Type")),
                repeated("points", 3, ".foxglove.Point2"),
                field("outline_color", 4, TYPE_MESSAGE, col),
                repeated("outline_colors", 5, ".foxglove.Color"),
                field("fill_color", 6, TYPE_MESSAGE, col),
                field("thickness", 7, TYPE_DOUBLE, None),
            ],
            &[("Type", &[("UNKNOWN", 0), ("POINTS", 1), ("LINE_LOOP", 2), ("LINE_STRIP", 3), ("LINE_LIST", 4)])],
        ),
        message(
            "TextAnnotation",
            &[
                field("timestamp", 1, TYPE_MESSAGE, ts),
                field("position", 2, TYPE_MESSAGE, point),
                field("text", 3, TYPE_STRING, None),
                field("font_size", 4, TYPE_DOUBLE, None),
                field("text_color", 5, TYPE_MESSAGE, col),
                field("background_color", 6, TYPE_MESSAGE, col),
            ],
            &[],
        ),
        message(
            "ImageAnnotations",
            &[
                repeated("circles", 1, ".foxglove.CircleAnnotation"),
                repeated("points", 2, ".foxglove.PointsAnnotation"),
                repeated("texts", 3, ".foxglove.TextAnnotation"),
            ],
            &[],
        ),
    ];
    let annotations = file_of("foxglove/ImageAnnotations.proto", "foxglove", &["google/protobuf/timestamp.proto"], &messages);
    let mut set = Vec::new();
    bytes(&mut set, 1, &timestamp_file());
    bytes(&mut set, 1, &annotations);
    set
}
