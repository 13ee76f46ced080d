"""Which topics a robot log's colour, depth and CameraInfo come from (given, or the one obvious candidate)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ...errors import RecordingError
from .messages import CAMERA_INFO, COLOR_ENCODINGS, COMPRESSED, IMAGE


@dataclass
class _Topic:
    name: str
    msgtype: str
    count: int
    kind: str = ""  # color / mono / depth / unknown for image topics
    encoding: str = ""
    frame_id: str = ""
    size: tuple[int, int] | None = None
    connections: list = field(default_factory=list)



class TopicPicker:
    """``RosbagSource``'s topic choice; reads ``self.topics`` and ``self.file``, writes ``self.picked``."""

    def _need(self, name: str, option: str) -> _Topic:
        if name not in self.topics:
            raise RecordingError(self.file, f"{option} {name}: no such topic; topics: " + ", ".join(self.topics))
        return self.topics[name]

    def _pick_image(self, role: str, given: str | None) -> _Topic:
        option = f"--{role}-topic"
        word = "colour" if role == "color" else role
        if given:
            t = self._need(given, option)
            if t.msgtype not in (IMAGE, COMPRESSED):
                raise RecordingError(self.file, f"{option} {given} is a {t.msgtype}, not an Image or CompressedImage")
            want = ("color", "mono") if role == "color" else ("depth",)
            if t.kind not in want:
                raise RecordingError(self.file, f"{option} {given}: encoding {t.encoding!r} is not a supported "
                                                f"{word} encoding (colour: {', '.join(COLOR_ENCODINGS)}, jpeg, png; "
                                                f"depth: 16UC1, mono16, 32FC1, compressedDepth)")
            self.picked[role] = f"{given} (given)"
            return t
        if role == "color":
            cands = [t for t in self.topics.values() if t.kind == "color"] or \
                    [t for t in self.topics.values() if t.kind == "mono"]
            why = "the only colour image topic"
        else:
            cands = [t for t in self.topics.values() if t.kind == "depth"]
            why = "the only depth image topic"
            if len(cands) > 1:  # the one registered to colour: same camera frame, else an "aligned" name
                same = [t for t in cands if t.frame_id == self.color.frame_id]
                aligned = [t for t in cands if "aligned" in t.name]
                if len(same) == 1:
                    cands, why = same, f"the only depth topic in the colour image's frame {self.color.frame_id}"
                elif len(aligned) == 1:
                    cands, why = aligned, "the only depth topic aligned to colour"
        if len(cands) > 1:  # raw and compressed of one stream: the raw one holds the exact pixels
            bases = {t.name.removesuffix("/compressed").removesuffix("/compressedDepth") for t in cands}
            if len(bases) == 1:
                cands = [t for t in cands if t.msgtype == IMAGE] or cands[:1]
                why = "raw and compressed of one stream: the raw one"
        if not cands:
            unknown = [f"{t.name} ({t.encoding})" for t in self.topics.values() if t.kind == "unknown"]
            raise RecordingError(self.file, f"no {word} image topic"
                                 + (f" with a supported encoding (unsupported: {', '.join(unknown)})" if unknown else "")
                                 + "; topics: " + ", ".join(f"{t.name} ({t.msgtype})" for t in self.topics.values()))
        if len(cands) > 1:
            raise RecordingError(self.file, f"several {word} image topics, choose one with {option}: "
                                 + ", ".join(f"{t.name} ({t.encoding})" for t in cands))
        self.picked[role] = f"{cands[0].name} ({why})"
        return cands[0]

    def _pick_info(self, given: str | None) -> _Topic:
        if given:
            t = self._need(given, "--info-topic")
            if t.msgtype != CAMERA_INFO:
                raise RecordingError(self.file, f"--info-topic {given} is a {t.msgtype}, not a CameraInfo")
            self.picked["info"] = f"{given} (given)"
            return t
        cands = [t for t in self.topics.values() if t.msgtype == CAMERA_INFO and t.count]
        if not cands:
            raise RecordingError(self.file, f"no sensor_msgs/CameraInfo topic: the colour topic {self.color.name} "
                                            "needs one for its intrinsics (record the camera_info topic)")
        why = "the only CameraInfo topic"
        if len(cands) > 1:
            ns = self.color.name.rsplit("/image", 1)[0]
            near = [t for t in cands if t.name.startswith(ns + "/")]
            if len(near) == 1:
                cands, why = near, f"the CameraInfo beside the colour topic ({ns}/)"
        if len(cands) > 1:
            raise RecordingError(self.file, "several CameraInfo topics, choose one with --info-topic: "
                                 + ", ".join(t.name for t in cands))
        self.picked["info"] = f"{cands[0].name} ({why})"
        return cands[0]
