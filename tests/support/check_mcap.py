"""Reads an MCAP recording with the reference Python reader (CRC validation on) and decodes every
message: the protobuf images and image annotations through the file's own FileDescriptorSets, the
JSON channels as JSON; a digest of every camera image's pixels.
Prints a JSON summary for the Rust test to check. Usage: check_mcap.py FILE"""

import hashlib
import io
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def image_row(image, message) -> list:
    """A foxglove.RawImage as [frame_id, width, height, encoding, bytes, log_time]; a
    foxglove.CompressedImage, decoded by Pillow, as [frame_id, width, height, format, decoded bytes,
    log_time]."""
    if hasattr(image, "format"):
        from PIL import Image

        decoded = Image.open(io.BytesIO(image.data))
        decoded.load()
        return [image.frame_id, decoded.width, decoded.height, image.format, len(decoded.tobytes()), message.log_time]
    return [image.frame_id, image.width, image.height, image.encoding, len(image.data), message.log_time]


def main(path: str) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        out = {
            "schemas": sorted(f"{s.name}:{s.encoding}" for s in summary.schemas.values()),
            "chunk_compressions": sorted({c.compression for c in summary.chunk_indexes}),
            "topics": {},
            "metadata": {m.name: dict(m.metadata) for m in reader.iter_metadata()},
            "images": [],
            # [topic, log_time, sha256 of its data: raw pixels, or the compressed bytes] per camera image
            "image_sha256": [],
            "events": [],
            "actions": 0,
            "annotations": [],
            "foresight": [],
        }
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
            if channel.topic.startswith("/camera/"):
                out["images"].append(image_row(decoded, message))
                out["image_sha256"].append([channel.topic, message.log_time, hashlib.sha256(decoded.data).hexdigest()])
            elif channel.topic == "/episode":
                out["events"].append(decoded)
            elif channel.topic == "/action":
                out["actions"] += 1
            elif channel.topic.endswith("/tracks"):
                strips = [p for p in decoded.points if p.type == 3]
                dots = [p for p in decoded.points if p.type == 1]
                out["annotations"].append({
                    "topic": channel.topic, "strips": len(strips), "strip_points": len(strips[0].points),
                    "segment_colors": len(strips[0].outline_colors), "dots": len(dots[0].points),
                    "first": [strips[0].points[0].x, strips[0].points[0].y], "log_time": message.log_time,
                })
            elif channel.topic.endswith("/change"):
                out["images"].append([*image_row(decoded, message), channel.topic])
            elif channel.topic == "/foresight":
                out["foresight"].append(decoded)
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
