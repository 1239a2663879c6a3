"""Work-piece detectors (backends.ObjectBackend) and per-frame presence probabilities.

The thesis ran a custom-trained YOLOv4 (Darknet) on every frame and kept, per work piece, the
probability of its best detection, set to 0 below the task's threshold (ECH 0.85, CCD 0.95 in
params/tasks/*.yaml `object_threshold`). Three ways to get detections, all giving
backends.Detection (label = work-piece name, score in [0, 1], box x, y, w, h in colour pixels):

1. `YoloDnnDetector`: a YOLO network the user trained, run with OpenCV's DNN module.
   - Darknet cfg + weights (the thesis's YOLOv4; cv2.dnn.readNetFromDarknet; the cfg defaults to the
     .cfg of the same name beside the weights). OpenCV silently
     reads a truncated weights file as garbage, so the file size is checked against the size the
     cfg implies (`darknet_weights_bytes`) before loading. Input size comes from the cfg's [net]
     width/height; the image is resized without padding unless the cfg says `letter_box=1` (as
     Darknet itself does). OpenCV's YOLO layer outputs rows (cx, cy, w, h relative to the input,
     objectness, class scores already multiplied by the objectness).
   - ONNX exports of newer YOLOs (cv2.dnn.readNetFromONNX), letterboxed with grey 114 padding as
     Ultralytics does. Two output layouts, told apart by the class count of the names file:
     YOLOv5 (1, N, 5 + C) = (cx, cy, w, h in input pixels, objectness, class probabilities) with
     score = objectness x class probability, and YOLOv8/v11 (1, 4 + C, N) = (cx, cy, w, h, class
     scores) without objectness.
   Candidates above `conf_threshold` are mapped back to the image, clipped to it, and reduced by
   class-wise NMS (cv2.dnn.NMSBoxesBatched). Decoding is split into pure functions
   (`decode_darknet`, `decode_yolov5`, `decode_yolov8`, `select_detections`) tested on generated
   tensors. Class names come from a Darknet `.names`/text file (one per line) or an Ultralytics
   data YAML (`names:` list or {id: name}); `class_map` renames detector classes to work pieces.
2. Detection files written by the detector beforehand, read as `PrecomputedDetections` (looked up
   by frame index, not run on the image): Darknet's `detector test ... -ext_output -out result.json`
   (a list of {frame_id, filename, objects: [{class_id, name, relative_coordinates{center_x,
   center_y, width, height}, confidence}]}); frame_id counts from 1, so recording frame =
   frame_id - 1, or the last number in `filename` with `frame_from="filename"`) and YOLO txt
   folders (one `<stem><number>.txt` per frame, lines `class cx cy w h [conf]` normalised to the
   image; a missing conf means a hand label, score 1; Ultralytics writes no file for a frame
   without detections and numbers video frames from 1 — pass first_number=1). Errors name file and line.
3. `ColourMarkerDetector`: saturated coloured parts (and the synthetic source's coloured boxes)
   found by HSV ranges from params/markers/<name>.yaml: each piece's pixels in its ranges (`masks`;
   `detect` finds them among the pixels of one inRange over the box around all ranges), external contours,
   blobs below `min_area` dropped, score = solidity (pixel area / convex-hull pixel area: a whole
   box seen from any angle ~1, a box partly covered by a hand lower) x a ramp from 0 at `min_area`
   to 1 at `full_area` (a blob barely above the noise floor is not trusted fully). Areas are
   fractions of the image, so one file fits every resolution.

`object_registry.open_object_source(spec)` builds any of them from a string (notebooks, command line),
through the registry `OBJECT_SOURCES` (there; grammar: core.scheme_strings; `OBJECT_SOURCES.describe()` lists
the options):
"markers[:<name or yaml>]", "yolo:<model.onnx|model.weights>?names=<file>[&config=<cfg>&conf=0.25&nms=0.45
&size=640x640&layout=auto]", "darknet-json:<result.json>[?frame_from=frame_id&first=1]",
"yolo-txt:<folder>?names=<file>[&first=0]", "none".

`presence(detections, pieces, threshold)`: per piece the best score, 0 below the threshold (the
thesis's rule); `max_scores` + `apply_threshold` are its two halves, used by extraction to store
the raw scores and apply the threshold when the dataset is assembled.

Class-names files and detection files (item 2) are read in detection_files.py.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from ..core.interfaces import Detection, ObjectBackend
from ..core.markers import MarkerSpec, load_marker_config
from ..core.scheme_strings import Spec
from .detection_files import (  # the names callers import from here too
    DetectionFileError as DetectionFileError,
)
from .detection_files import (
    ObjectDetectorError,
    read_class_names,
)
from .detection_files import (
    PrecomputedDetections as PrecomputedDetections,
)
from .detection_files import (  # object_registry's factories call them from here
    read_darknet_json as read_darknet_json,
)
from .detection_files import (
    read_yolo_txt as read_yolo_txt,
)

LETTERBOX_FILL = 114  # Ultralytics' padding grey


# ----------------------------------------------------------------------------- presence


def max_scores(detections: Sequence[Detection], pieces: Sequence[str]) -> np.ndarray:
    """(len(pieces),) float32: the best score of each piece among `detections`, 0 where none."""
    index = {p: i for i, p in enumerate(pieces)}
    out = np.zeros(len(pieces), dtype=np.float32)
    for d in detections:
        i = index.get(d.label)
        if i is not None and d.score > out[i]:
            out[i] = d.score
    return out


def apply_threshold(scores: np.ndarray, threshold: float) -> np.ndarray:
    """Scores below `threshold` set to 0 (the thesis's acceptance rule); the rest kept as probabilities."""
    if not 0 <= threshold <= 1:
        raise ValueError(f"object threshold must be in [0, 1], got {threshold!r}")
    scores = np.asarray(scores, dtype=np.float32)
    return np.where(scores >= threshold, scores, np.float32(0.0))


def presence(detections: Sequence[Detection], pieces: Sequence[str], threshold: float) -> dict[str, float]:
    """{piece: probability} for one frame: the best detection's score, 0 below `threshold` or when unseen."""
    return dict(zip(pieces, apply_threshold(max_scores(detections, pieces), threshold).tolist()))


@runtime_checkable
class FrameDetections(Protocol):
    """Detections computed beforehand, looked up by the recording's frame index."""

    name: str

    def detections_at(self, frame: int) -> list[Detection]: ...


def detections_for(objects: ObjectBackend | FrameDetections, frame: int, image_bgr: np.ndarray) -> list[Detection]:
    """Detections of one frame from either kind of object source."""
    if isinstance(objects, FrameDetections):
        return objects.detections_at(frame)
    return objects.detect(image_bgr)


# ----------------------------------------------------------------------------- network input


@dataclass(frozen=True)
class InputTransform:
    """How the image was fitted into the network input: input = image * scale + pad (per axis)."""

    scale_x: float
    scale_y: float
    pad_x: float = 0.0
    pad_y: float = 0.0

    def to_image(self, boxes_cxcywh: np.ndarray) -> np.ndarray:
        """(N, 4) centre boxes in network-input pixels -> (N, 4) x, y, w, h (top-left) in image pixels."""
        b = np.asarray(boxes_cxcywh, dtype=np.float64).reshape(-1, 4)
        cx = (b[:, 0] - self.pad_x) / self.scale_x
        cy = (b[:, 1] - self.pad_y) / self.scale_y
        w, h = b[:, 2] / self.scale_x, b[:, 3] / self.scale_y
        return np.stack([cx - w / 2, cy - h / 2, w, h], axis=1)


def input_transform(image_size: tuple[int, int], input_size: tuple[int, int], letterbox: bool) -> InputTransform:
    """The transform for an image (width, height) fitted into the input (width, height)."""
    (w, h), (iw, ih) = image_size, input_size
    if not letterbox:
        return InputTransform(iw / w, ih / h)
    r = min(iw / w, ih / h)
    nw, nh = int(round(w * r)), int(round(h * r))
    return InputTransform(nw / w, nh / h, (iw - nw) // 2, (ih - nh) // 2)


def make_blob(image_bgr: np.ndarray, input_size: tuple[int, int], letterbox: bool) -> tuple[np.ndarray, InputTransform]:
    """NCHW float32 RGB blob in [0, 1] for a YOLO network, and how to map its boxes back."""
    h, w = image_bgr.shape[:2]
    t = input_transform((w, h), input_size, letterbox)
    if letterbox:
        nw, nh = int(round(w * t.scale_x)), int(round(h * t.scale_y))
        resized = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
        top, left = int(t.pad_y), int(t.pad_x)
        image_bgr = cv2.copyMakeBorder(
            resized,
            top,
            input_size[1] - nh - top,
            left,
            input_size[0] - nw - left,
            cv2.BORDER_CONSTANT,
            value=(LETTERBOX_FILL,) * 3,
        )
    blob = cv2.dnn.blobFromImage(image_bgr, 1 / 255.0, tuple(input_size), swapRB=True, crop=False)
    return blob, t


# ----------------------------------------------------------------------------- output decoding


@dataclass(frozen=True)
class Candidates:
    """Boxes before NMS: (N, 4) cx, cy, w, h in network-input pixels, (N,) best score and class id."""

    boxes: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray


def _best_class(boxes: np.ndarray, class_scores: np.ndarray) -> Candidates:
    ids = np.argmax(class_scores, axis=1) if class_scores.size else np.zeros(len(boxes), dtype=np.int64)
    scores = class_scores[np.arange(len(ids)), ids] if class_scores.size else np.zeros(len(boxes))
    return Candidates(boxes.astype(np.float64), scores.astype(np.float64), ids.astype(np.int64))


def decode_darknet(outputs: Sequence[np.ndarray], input_size: tuple[int, int]) -> Candidates:
    """OpenCV's Darknet YOLO-layer outputs: rows (cx, cy, w, h relative to the input, objectness,
    class scores already times objectness), one array per YOLO layer."""
    rows = np.concatenate([np.asarray(o, dtype=np.float64).reshape(-1, o.shape[-1]) for o in outputs], axis=0)
    boxes = rows[:, :4] * np.array([input_size[0], input_size[1], input_size[0], input_size[1]], dtype=np.float64)
    return _best_class(boxes, rows[:, 5:])


def decode_yolov5(output: np.ndarray) -> Candidates:
    """YOLOv5-style (1, N, 5 + C): cx, cy, w, h (input pixels), objectness, class probabilities."""
    rows = np.asarray(output, dtype=np.float64).reshape(-1, output.shape[-1])
    return _best_class(rows[:, :4], rows[:, 5:] * rows[:, 4:5])


def decode_yolov8(output: np.ndarray) -> Candidates:
    """YOLOv8/v11-style (1, 4 + C, N): cx, cy, w, h (input pixels), class scores; no objectness."""
    rows = np.asarray(output, dtype=np.float64).reshape(output.shape[-2], output.shape[-1]).T
    return _best_class(rows[:, :4], rows[:, 4:])


def onnx_layout(shape: Sequence[int], n_classes: int) -> str:
    """'yolov5' or 'yolov8' for an output of `shape` from a network of `n_classes` classes."""
    shape = tuple(int(s) for s in shape)
    if len(shape) == 2:
        shape = (1, *shape)
    if len(shape) != 3 or shape[0] != 1:
        raise ObjectDetectorError(f"YOLO output of shape {shape} is neither (1, N, 5 + C) nor (1, 4 + C, N)")
    v5, v8 = shape[2] == 5 + n_classes, shape[1] == 4 + n_classes
    if v5 and v8:
        raise ObjectDetectorError(f"YOLO output {shape} fits both layouts for {n_classes} classes; pass layout=")
    if v5:
        return "yolov5"
    if v8:
        return "yolov8"
    raise ObjectDetectorError(
        f"YOLO output of shape {shape} does not fit {n_classes} classes: expected "
        f"(1, N, {5 + n_classes}) (YOLOv5) or (1, {4 + n_classes}, N) (YOLOv8); "
        f"does the names file belong to this model?"
    )


def select_detections(
    candidates: Candidates,
    transform: InputTransform,
    image_size: tuple[int, int],
    names: Sequence[str],
    conf_threshold: float = 0.25,
    nms_threshold: float = 0.45,
    class_map: Mapping[str, str] | None = None,
    max_candidates: int = 1000,
) -> list[Detection]:
    """Candidates above `conf_threshold` (at most the `max_candidates` best: NMS is quadratic, and a
    badly trained or mismatched network can put thousands above the threshold), mapped to image
    pixels, clipped, class-wise NMS; best first."""
    keep = np.flatnonzero(candidates.scores >= conf_threshold)
    if not len(keep):
        return []
    if len(keep) > max_candidates:
        keep = keep[np.argpartition(-candidates.scores[keep], max_candidates - 1)[:max_candidates]]
    boxes = transform.to_image(candidates.boxes[keep])
    scores, ids = candidates.scores[keep], candidates.class_ids[keep]
    if (ids >= len(names)).any() or (ids < 0).any():
        raise ObjectDetectorError(f"class id {int(ids.max())} is beyond the {len(names)} class names")
    w, h = image_size
    x0 = np.clip(boxes[:, 0], 0, w)
    y0 = np.clip(boxes[:, 1], 0, h)
    x1 = np.clip(boxes[:, 0] + boxes[:, 2], 0, w)
    y1 = np.clip(boxes[:, 1] + boxes[:, 3], 0, h)
    boxes = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
    ok = (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
    boxes, scores, ids = boxes[ok], scores[ok], ids[ok]
    if not len(boxes):
        return []
    chosen = np.asarray(
        cv2.dnn.NMSBoxesBatched(
            boxes, scores.astype(np.float32), ids.astype(np.int32), float(conf_threshold), float(nms_threshold)
        ),
        dtype=np.int64,
    ).ravel()
    chosen = chosen[np.argsort(-scores[chosen], kind="stable")]
    class_map = class_map or {}
    return [
        Detection(
            label=class_map.get(names[ids[i]], names[ids[i]]),
            score=float(min(scores[i], 1.0)),
            box=tuple(float(v) for v in boxes[i]),
        )
        for i in chosen
    ]


# ----------------------------------------------------------------------------- Darknet cfg


def read_darknet_cfg(path: str | os.PathLike) -> list[tuple[str, dict[str, str]]]:
    """The sections of a Darknet .cfg file as (type, {key: value}) in file order."""
    path = Path(path)
    sections: list[tuple[str, dict[str, str]]] = []
    for n, raw in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        line = raw.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise ObjectDetectorError(f"{path} line {n}: section header {line!r} lacks ']'")
            sections.append((line[1:-1].strip().lower(), {}))
        elif "=" in line and sections:
            key, value = line.split("=", 1)
            sections[-1][1][key.strip()] = value.strip()
        else:
            raise ObjectDetectorError(
                f"{path} line {n}: {line!r} is neither '[section]' nor 'key=value' (is this a Darknet .cfg file?)"
            )
    if not sections or sections[0][0] not in ("net", "network"):
        raise ObjectDetectorError(f"{path}: a Darknet .cfg starts with a [net] section")
    return sections


_SAME_CHANNELS = ("shortcut", "maxpool", "upsample", "dropout", "sam", "scale_channels")


def darknet_weights_bytes(sections: list[tuple[str, dict[str, str]]]) -> int | None:
    """Bytes of the .weights file the cfg implies (20-byte header + float32 parameters), or None
    when the cfg uses a layer type this count does not know (then the size is not checked)."""
    channels: list[int] = []
    c = int(sections[0][1].get("channels", 3))
    floats = 0
    for i, (kind, opt) in enumerate(sections[1:]):
        if kind == "convolutional":
            f, size, groups = int(opt["filters"]), int(opt.get("size", 1)), int(opt.get("groups", 1))
            floats += f * (4 if int(opt.get("batch_normalize", 0)) else 1) + f * (c // groups) * size * size
            c = f
        elif kind == "route":
            refs = [int(v) for v in opt["layers"].split(",")]
            c = sum(channels[r if r >= 0 else i + r] for r in refs) // int(opt.get("groups", 1))
        elif kind == "reorg":
            c *= int(opt.get("stride", 2)) ** 2
        elif kind.startswith(("yolo", "region")) or kind in _SAME_CHANNELS:
            pass
        else:
            return None
        channels.append(c)
    return 20 + 4 * floats


# ----------------------------------------------------------------------------- YOLO with OpenCV DNN


class YoloDnnDetector:
    """A user's YOLO network (Darknet cfg + weights, or ONNX) run with OpenCV's DNN module."""

    def __init__(
        self,
        model: str | os.PathLike,
        names: str | os.PathLike | Sequence[str],
        config: str | os.PathLike | None = None,
        input_size: tuple[int, int] | None = None,
        conf_threshold: float = 0.25,
        nms_threshold: float = 0.45,
        letterbox: bool | None = None,
        layout: str = "auto",
        class_map: Mapping[str, str] | None = None,
    ):
        self.model = Path(model)
        self.names = read_class_names(names) if isinstance(names, (str, os.PathLike)) else [str(n) for n in names]
        self.conf_threshold, self.nms_threshold = float(conf_threshold), float(nms_threshold)
        self.class_map = dict(class_map or {})
        if layout not in ("auto", "yolov5", "yolov8"):
            raise ValueError(f"layout must be 'auto', 'yolov5' or 'yolov8', not {layout!r}")
        self.layout = layout
        if not self.model.is_file():
            raise ObjectDetectorError(
                f"{self.model}: YOLO model file not found (train or export it and give its "
                f"path: Darknet .weights with its .cfg, or an ONNX export)"
            )
        self.darknet = self.model.suffix.lower() == ".weights"
        if self.darknet:
            self._load_darknet(config, input_size, letterbox)
        elif self.model.suffix.lower() == ".onnx":
            self.input_size = tuple(input_size or (640, 640))
            self.letterbox = True if letterbox is None else bool(letterbox)
            self.net = self._read(lambda: cv2.dnn.readNetFromONNX(str(self.model)), "an ONNX model")
        else:
            raise ObjectDetectorError(
                f"{self.model}: expected a Darknet '.weights' file (with config=<.cfg>) or an '.onnx' export"
            )
        self.name = f"yolo-dnn:{self.model.name}"

    def _load_darknet(self, config, input_size, letterbox) -> None:
        if config is None and self.model.with_suffix(".cfg").is_file():
            config = self.model.with_suffix(".cfg")  # yolov4-obj.weights beside yolov4-obj.cfg
        if config is None:
            raise ObjectDetectorError(
                f"{self.model}: Darknet weights need their .cfg file (config=..., or a "
                f"{self.model.with_suffix('.cfg').name} beside them)"
            )
        cfg = Path(config)
        if not cfg.is_file():
            raise ObjectDetectorError(f"{cfg}: Darknet .cfg file not found")
        sections = read_darknet_cfg(cfg)
        net_opts = sections[0][1]
        expected = darknet_weights_bytes(sections)
        if expected is not None:
            header = self.model.read_bytes()[:12]
            if len(header) == 12:
                major, minor, _ = struct.unpack("<iii", header)
                expected -= 0 if (major * 10 + minor) >= 2 and major < 1000 and minor < 1000 else 4
            actual = self.model.stat().st_size
            if actual != expected:
                raise ObjectDetectorError(
                    f"{self.model}: {actual} bytes, but {cfg.name} needs {expected} "
                    f"(truncated download, or weights trained with another cfg?)"
                )
        self.input_size = tuple(input_size or (int(net_opts.get("width", 416)), int(net_opts.get("height", 416))))
        self.letterbox = bool(int(net_opts.get("letter_box", 0))) if letterbox is None else bool(letterbox)
        self.net = self._read(
            lambda: cv2.dnn.readNetFromDarknet(str(cfg), str(self.model)), f"Darknet weights for {cfg.name}"
        )

    def _read(self, load, what: str):
        try:
            net = load()
        except cv2.error as e:
            raise ObjectDetectorError(
                f"{self.model}: OpenCV cannot read it as {what} ({str(e).strip().splitlines()[-1]})"
            ) from e
        if net.empty():
            raise ObjectDetectorError(f"{self.model}: OpenCV read an empty network from it ({what})")
        return net

    def raw_outputs(self, image_bgr: np.ndarray) -> tuple[list[np.ndarray], InputTransform]:
        """The network's output tensors for one image and the input transform used."""
        blob, transform = make_blob(image_bgr, self.input_size, self.letterbox)
        self.net.setInput(blob)
        try:
            outs = self.net.forward(self.net.getUnconnectedOutLayersNames())
        except cv2.error as e:
            raise ObjectDetectorError(
                f"{self.model}: forward pass failed at input size {self.input_size} ({str(e).strip().splitlines()[-1]})"
            ) from e
        return list(outs), transform

    def decode(self, outputs: list[np.ndarray]) -> Candidates:
        if self.darknet:
            width = outputs[0].shape[-1]
            if width != 5 + len(self.names):
                raise ObjectDetectorError(
                    f"{self.model}: YOLO layer rows have {width} values but {len(self.names)} "
                    f"class names give {5 + len(self.names)}; wrong names file?"
                )
            return decode_darknet(outputs, self.input_size)
        if len(outputs) != 1:
            raise ObjectDetectorError(
                f"{self.model}: expected one output tensor, got shapes {[o.shape for o in outputs]}"
            )
        layout = self.layout if self.layout != "auto" else onnx_layout(outputs[0].shape, len(self.names))
        return decode_yolov5(outputs[0]) if layout == "yolov5" else decode_yolov8(outputs[0])

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        outputs, transform = self.raw_outputs(image_bgr)
        h, w = image_bgr.shape[:2]
        return select_detections(
            self.decode(outputs), transform, (w, h), self.names, self.conf_threshold, self.nms_threshold, self.class_map
        )


def _pixel_area(polygon: np.ndarray) -> float:
    """Pixels covered by a blob from its outline through the pixel centres: the polygon's area plus
    half its perimeter plus one (exact for axis-aligned rectangles: a w x h box gives w * h, where
    cv2.contourArea alone gives (w - 1)(h - 1), far too little for blobs of a few pixels)."""
    return cv2.contourArea(polygon) + cv2.arcLength(polygon, True) / 2 + 1


class ColourMarkerDetector:
    """Coloured work pieces found by HSV ranges (module docstring, item 3).

    `config` is a marker file name (params/markers/<name>.yaml), a YAML path, or what
    `load_marker_config` returned; `pieces` keeps only those pieces (each must have a colour).
    """

    def __init__(self, config: str | os.PathLike | dict = "synthetic", pieces: Sequence[str] | None = None):
        cfg = config if isinstance(config, dict) else load_marker_config(config)
        markers = cfg["markers"]
        if pieces is not None:
            known = {m.piece for m in markers}
            lacking = [p for p in pieces if p not in known]
            if lacking:
                raise ObjectDetectorError(
                    f"{cfg.get('source', 'marker config')}: no colour for work pieces {lacking} "
                    f"(it has {sorted(known)})"
                )
            markers = [m for m in markers if m.piece in set(pieces)]
        self.markers: list[MarkerSpec] = list(markers)
        self.min_area, self.full_area = cfg["min_area"], cfg["full_area"]
        self.max_per_piece = cfg["max_per_piece"]
        self.name = f"colour-markers:{Path(cfg.get('source', 'config')).stem}"
        ranges = np.array([r for m in self.markers for r in m.hsv_ranges], dtype=np.uint8).reshape(-1, 2, 3)
        # every range inside one box: a pixel outside it is in no piece's mask (`_piece_pixels`)
        self._any_lo = ranges[:, 0].min(axis=0) if len(ranges) else np.zeros(3, np.uint8)
        self._any_hi = ranges[:, 1].max(axis=0) if len(ranges) else np.zeros(3, np.uint8)

    def masks(self, image_bgr: np.ndarray) -> dict[str, np.ndarray]:
        """{piece: uint8 mask} of the pixels inside the piece's HSV ranges."""
        hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
        out = {}
        for m in self.markers:
            mask = cv2.inRange(hsv, m.hsv_ranges[0][0], m.hsv_ranges[0][1])
            for lo, hi in m.hsv_ranges[1:]:
                mask |= cv2.inRange(hsv, lo, hi)
            out[m.piece] = mask
        return out

    def _piece_pixels(self, image_bgr: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{piece: (rows, columns) of the pixels `masks` sets}, from the few pixels inside the box around
        all ranges: one inRange over the image instead of one per range (markers cover a small part
        of a frame), the same pixels."""
        hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
        candidates = cv2.inRange(hsv, self._any_lo, self._any_hi)
        x, y, w, h = cv2.boundingRect(candidates)  # of the nonzero pixels; findNonZero only scans there
        found = cv2.findNonZero(candidates[y : y + h, x : x + w]) if w else None
        xy = found.reshape(-1, 2) if found is not None else np.zeros((0, 2), np.int64)
        ys, xs = xy[:, 1] + y, xy[:, 0] + x
        values = hsv[ys, xs]
        out = {}
        for m in self.markers:
            inside = np.zeros(len(values), dtype=bool)
            for lo, hi in m.hsv_ranges:
                inside |= ((values >= np.asarray(lo, np.uint8)) & (values <= np.asarray(hi, np.uint8))).all(axis=1)
            out[m.piece] = (ys[inside], xs[inside])
        return out

    def _blob_outlines(self, pixels: tuple[np.ndarray, np.ndarray], shape: tuple[int, int]) -> list[np.ndarray]:
        """External contours of the mask that has `pixels` (rows, columns) set: traced in the box around
        them with a 2-pixel margin (clipped at the image's edge), offset back to image coordinates,
        which gives what findContours gives on the whole mask."""
        ys, xs = pixels
        if not len(ys):
            return []
        h, w = shape
        y0, y1 = max(int(ys.min()) - 2, 0), min(int(ys.max()) + 3, h)
        x0, x1 = max(int(xs.min()) - 2, 0), min(int(xs.max()) + 3, w)
        mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        mask[ys - y0, xs - x0] = 255
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x0, y0))
        return list(contours)

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        h, w = image_bgr.shape[:2]
        min_area, full_area = self.min_area * w * h, self.full_area * w * h
        found = []
        for piece, pixels in self._piece_pixels(image_bgr).items():
            contours = self._blob_outlines(pixels, (h, w))
            blobs = []
            for c in contours:
                area = _pixel_area(c)
                if area < min_area:
                    continue
                ramp = 1.0 if full_area <= min_area else min(1.0, (area - min_area) / (full_area - min_area))
                score = area / _pixel_area(cv2.convexHull(c)) * ramp
                box = tuple(float(v) for v in cv2.boundingRect(c))
                blobs.append((area, Detection(piece, float(min(score, 1.0)), box)))
            blobs.sort(key=lambda b: -b[0])
            found.extend(d for _, d in blobs[: self.max_per_piece])
        return found


# ----------------------------------------------------------------------------- by name


def _yolo(spec: Spec, **context) -> YoloDnnDetector:
    o = spec.options
    return YoloDnnDetector(
        spec.arg,
        o["names"],
        config=o.get("config"),
        input_size=o.get("size"),
        conf_threshold=o.get("conf", 0.25),
        nms_threshold=o.get("nms", 0.45),
        layout=o.get("layout", "auto"),
    )
