"""Object backends: YOLO decoding and the OpenCV DNN path, detection files, colour markers, presence."""

import struct

import cv2
import numpy as np
import pytest
import yaml

from har_utils.core.interfaces import Detection, ObjectBackend
from har_utils.core.markers import MarkerConfigError, load_marker_config
from har_utils.core.tasks import load_task
from har_utils.perception.object_registry import open_object_source
from har_utils.perception.objects import (
    ColourMarkerDetector,
    DetectionFileError,
    FrameDetections,
    InputTransform,
    ObjectDetectorError,
    YoloDnnDetector,
    apply_threshold,
    darknet_weights_bytes,
    decode_darknet,
    decode_yolov5,
    decode_yolov8,
    input_transform,
    make_blob,
    max_scores,
    onnx_layout,
    presence,
    read_class_names,
    read_darknet_cfg,
    read_darknet_json,
    read_yolo_txt,
    select_detections,
)

ECH = load_task("ech")
CCD = load_task("ccd")


# ----------------------------------------------------------------------------- presence


def test_presence_keeps_the_best_score_per_piece_and_zeroes_below_the_task_threshold():
    dets = [
        Detection("roller", 0.90, (0, 0, 5, 5)),
        Detection("roller", 0.97, (10, 0, 5, 5)),
        Detection("shunt_bracket", 0.60, (0, 0, 5, 5)),
        Detection("person", 0.99, (0, 0, 50, 50)),
    ]
    pieces = ECH["work_pieces"]
    assert ECH["object_threshold"] == 0.85 and CCD["object_threshold"] == 0.95
    p = presence(dets, pieces, ECH["object_threshold"])
    assert list(p) == pieces
    assert p["roller"] == pytest.approx(0.97) and p["shunt_bracket"] == 0.0 and p["labyrinth_hanger"] == 0.0
    np.testing.assert_allclose(max_scores(dets, pieces), [0.97, 0, 0.6, 0, 0], atol=1e-6)
    ring = [Detection("white_ring", 0.9, (0, 0, 1, 1))]
    assert presence(ring, CCD["work_pieces"], CCD["object_threshold"])["white_ring"] == 0.0  # 0.9 < 0.95
    assert presence(ring, CCD["work_pieces"], 0.85)["white_ring"] == pytest.approx(0.9)
    np.testing.assert_allclose(apply_threshold(np.array([[0.5, 0.95, 0.96]]), 0.95), [[0, 0.95, 0.96]], atol=1e-7)
    with pytest.raises(ValueError, match="threshold"):
        apply_threshold(np.zeros(2), 1.5)


# ----------------------------------------------------------------------------- decoding (generated tensors)

NAMES = ["roller", "labyrinth_hanger", "shunt_bracket"]
# Known boxes in a 1280x720 image: (x, y, w, h, class, score)
KNOWN = [
    (100.0, 200.0, 80.0, 60.0, 0, 0.92),
    (700.0, 300.0, 40.0, 120.0, 2, 0.88),
    (1000.0, 500.0, 100.0, 100.0, 1, 0.75),
]


def _input_boxes(transform: InputTransform, boxes):
    """Image x, y, w, h -> network-input cx, cy, w, h (the inverse of InputTransform.to_image)."""
    out = []
    for x, y, w, h, *_ in boxes:
        out.append(
            [
                (x + w / 2) * transform.scale_x + transform.pad_x,
                (y + h / 2) * transform.scale_y + transform.pad_y,
                w * transform.scale_x,
                h * transform.scale_y,
            ]
        )
    return np.array(out)


def _v8_tensor(transform, n_noise=200, seed=0):
    """(1, 4 + C, N): the known boxes, a weaker duplicate of the first (suppressed by NMS), a box of
    another class overlapping it (kept: NMS is per class) and low-score noise."""
    rng = np.random.default_rng(seed)
    C = len(NAMES)
    boxes = _input_boxes(transform, KNOWN)
    dup = boxes[0] + [3, 2, 0, 0]
    rows = [np.r_[b, np.eye(C)[c] * s] for b, (*_, c, s) in zip(boxes, KNOWN)]
    rows += [np.r_[dup, np.eye(C)[0] * 0.80], np.r_[dup, np.eye(C)[1] * 0.70]]
    noise = np.c_[
        rng.uniform(0, 640, (n_noise, 2)), rng.uniform(5, 50, (n_noise, 2)), rng.uniform(0, 0.2, (n_noise, C))
    ]
    table = np.vstack([*rows, noise])
    return table.T[None].astype(np.float32)


def test_input_transform_letterbox_and_resize():
    t = input_transform((1280, 720), (640, 640), letterbox=True)
    assert (t.scale_x, t.scale_y, t.pad_x, t.pad_y) == (0.5, 0.5, 0, 140)
    r = input_transform((1280, 720), (416, 416), letterbox=False)
    assert r.scale_x == pytest.approx(416 / 1280) and r.scale_y == pytest.approx(416 / 720) and r.pad_y == 0
    for tr in (t, r):
        back = tr.to_image(_input_boxes(tr, KNOWN))
        np.testing.assert_allclose(back, [k[:4] for k in KNOWN], atol=1e-9)
    blob, t2 = make_blob(np.full((720, 1280, 3), 255, np.uint8), (640, 640), letterbox=True)
    assert blob.shape == (1, 3, 640, 640) and t2 == t
    assert blob[0, 0, 0, 0] == pytest.approx(114 / 255) and blob[0, 0, 320, 320] == pytest.approx(1.0)


def test_yolov8_output_decodes_to_the_known_boxes_with_classwise_nms():
    t = input_transform((1280, 720), (640, 640), letterbox=True)
    out = _v8_tensor(t)
    assert onnx_layout(out.shape, len(NAMES)) == "yolov8"
    dets = select_detections(decode_yolov8(out), t, (1280, 720), NAMES, conf_threshold=0.5, nms_threshold=0.45)
    got = {(d.label, round(d.score, 2)): d.box for d in dets}
    assert set(got) == {
        ("roller", 0.92),
        ("shunt_bracket", 0.88),
        ("labyrinth_hanger", 0.75),
        ("labyrinth_hanger", 0.7),
    }
    for x, y, w, h, c, s in KNOWN:
        np.testing.assert_allclose(got[(NAMES[c], s)], (x, y, w, h), atol=1e-3)
    assert [d.score for d in dets] == sorted((d.score for d in dets), reverse=True)
    renamed = select_detections(decode_yolov8(out), t, (1280, 720), NAMES, 0.9, class_map={"roller": "rollers"})
    assert [d.label for d in renamed] == ["rollers"]


def test_yolov5_output_multiplies_objectness_and_class_probability():
    t = input_transform((1280, 720), (640, 640), letterbox=True)
    boxes = _input_boxes(t, KNOWN)
    C = len(NAMES)
    rows = [np.r_[b, 0.5 if c == 2 else 1.0, np.eye(C)[c] * s] for b, (*_, c, s) in zip(boxes, KNOWN)]
    out = np.vstack(rows)[None].astype(np.float32)  # (1, N, 5 + C)
    assert onnx_layout(out.shape, C) == "yolov5"
    dets = select_detections(decode_yolov5(out), t, (1280, 720), NAMES, conf_threshold=0.5)
    assert {d.label: round(d.score, 3) for d in dets} == {"roller": 0.92, "labyrinth_hanger": 0.75}  # 0.5 x 0.88 < 0.5


def test_darknet_rows_are_relative_to_the_input_and_boxes_are_clipped_to_the_image():
    rows = np.array(
        [[0.5, 0.5, 0.2, 0.4, 0.9, 0.0, 0.85, 0.0], [0.02, 0.5, 0.1, 0.1, 0.9, 0.0, 0.0, 0.7]], np.float32
    )  # second box crosses the left edge
    t = input_transform((640, 480), (416, 416), letterbox=False)
    dets = select_detections(decode_darknet([rows], (416, 416)), t, (640, 480), NAMES, 0.5)
    assert [d.label for d in dets] == ["labyrinth_hanger", "shunt_bracket"]
    np.testing.assert_allclose(dets[0].box, (256, 144, 128, 192), atol=1e-3)
    np.testing.assert_allclose(dets[1].box, (0, 216, 0.02 * 640 + 32, 48), atol=1e-3)


def test_layout_errors_name_the_shapes():
    with pytest.raises(ObjectDetectorError, match=r"\(1, N, 8\).*\(1, 7, N\)"):
        onnx_layout((1, 84, 8400), 3)
    with pytest.raises(ObjectDetectorError, match="neither"):
        onnx_layout((2, 7, 100), 3)


# ----------------------------------------------------------------------------- the OpenCV DNN path


def _varint(n):
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(num, payload):
    if isinstance(payload, int):
        return _varint(num << 3) + _varint(payload)
    payload = payload.encode() if isinstance(payload, str) else payload
    return _varint(num << 3 | 2) + _varint(len(payload)) + payload


def _tensor(name, arr):
    dtype = {np.dtype("float32"): 1, np.dtype("int64"): 7}[arr.dtype]
    dims = b"".join(_field(1, int(d)) for d in arr.shape)
    return dims + _field(2, dtype) + _field(8, name) + _field(9, arr.tobytes())


def _value_info(name, shape):
    dims = b"".join(_field(1, _field(1, int(d))) for d in shape)
    return _field(1, name) + _field(2, _field(1, _field(1, 1) + _field(2, dims)))


def _node(op, inputs, outputs, attrs=b""):
    return (
        b"".join(_field(1, i) for i in inputs)
        + b"".join(_field(2, o) for o in outputs)
        + _field(3, f"{op}_{outputs[0]}")
        + _field(4, op)
        + attrs
    )


def write_fixed_output_onnx(path, output: np.ndarray, size: int):
    """A real ONNX file (protobuf written by hand: the `onnx` package is not installed) whose single
    output is `output` for any image: GlobalAveragePool -> 1x1 Conv (zero weights, bias = output) -> Reshape."""
    k = int(output.size)
    kernel = _field(5, _field(1, "kernel_shape") + _field(8, 1) + _field(8, 1) + _field(20, 7))
    graph = (
        _field(1, _node("GlobalAveragePool", ["images"], ["pooled"]))
        + _field(1, _node("Conv", ["pooled", "W", "B"], ["flat"], kernel))
        + _field(1, _node("Reshape", ["flat", "shape"], ["output0"]))
        + _field(2, "fixed")
        + _field(5, _tensor("W", np.zeros((k, 3, 1, 1), np.float32)))
        + _field(5, _tensor("B", output.astype(np.float32).ravel()))
        + _field(5, _tensor("shape", np.array(output.shape, np.int64)))
        + _field(11, _value_info("images", [1, 3, size, size]))
        + _field(12, _value_info("output0", output.shape))
    )
    opset = _field(8, _field(1, "") + _field(2, 13))
    path.write_bytes(_field(1, 7) + _field(2, "har_utils-test") + _field(7, graph) + opset)
    return path


def test_onnx_model_runs_through_opencv_and_boxes_come_back_in_image_pixels(tmp_path):
    t = input_transform((1280, 720), (320, 320), letterbox=True)
    model = write_fixed_output_onnx(tmp_path / "yolov8n-custom.onnx", _v8_tensor(t, n_noise=50), 320)
    names = tmp_path / "data.yaml"
    names.write_text(yaml.safe_dump({"names": {0: "roller", 1: "labyrinth_hanger", 2: "shunt_bracket"}}))
    det = YoloDnnDetector(model, names, input_size=(320, 320), conf_threshold=0.5)
    assert isinstance(det, ObjectBackend) and det.name == "yolo-dnn:yolov8n-custom.onnx" and det.letterbox
    dets = det.detect(np.zeros((720, 1280, 3), np.uint8))
    got = {(d.label, round(d.score, 2)): d.box for d in dets}
    for x, y, w, h, c, s in KNOWN:
        np.testing.assert_allclose(got[(NAMES[c], s)], (x, y, w, h), atol=0.05)
    assert len(dets) == 4

    wrong = tmp_path / "two.names"
    wrong.write_text("a\nb\n")
    with pytest.raises(ObjectDetectorError, match=r"does not fit 2 classes.*names file"):
        YoloDnnDetector(model, wrong, input_size=(320, 320)).detect(np.zeros((720, 1280, 3), np.uint8))


def _darknet_files(tmp_path, cfg_text, params, header=(0, 2, 0)):
    cfg = tmp_path / "model.cfg"  # not beside-named: the detector must be told (or find net.cfg)
    cfg.write_text(cfg_text)
    weights = tmp_path / "net.weights"
    weights.write_bytes(struct.pack("<iiiQ", *header, 0) + np.asarray(params, np.float32).tobytes())
    return cfg, weights


TINY_CFG = """[net]
width=64
height=64
channels=3

[convolutional]
filters=8
size=1
stride=32
pad=0
activation=linear

[yolo]
mask=0
anchors=16,24
classes=3
num=1
"""


def test_darknet_weights_run_through_opencv(tmp_path):
    # bias = (x, y, w, h, objectness, 3 classes); zero weights: every grid cell predicts the same box
    bias = [0.0, 0.0, 0.0, 0.0, 3.0, -3.0, 2.0, -3.0]
    cfg, weights = _darknet_files(tmp_path, TINY_CFG, bias + [0.0] * (8 * 3))
    det = YoloDnnDetector(weights, NAMES, config=cfg, conf_threshold=0.5)
    assert det.input_size == (64, 64) and not det.letterbox
    dets = det.detect(np.zeros((480, 640, 3), np.uint8))
    score = 1 / (1 + np.exp(-3.0)) * 1 / (1 + np.exp(-2.0))
    assert len(dets) == 4 and {d.label for d in dets} == {"labyrinth_hanger"}
    assert all(d.score == pytest.approx(score, abs=1e-5) for d in dets)
    # cell centres (0.25 / 0.75 of the image); anchor 16x24 of the 64x64 input
    boxes = sorted(d.box for d in dets)
    np.testing.assert_allclose(boxes[0], (0.25 * 640 - 80, 0.25 * 480 - 90, 160, 180), atol=0.01)


def test_darknet_weight_count_follows_routes_shortcuts_and_upsampling(tmp_path):
    """A cfg with batch-norm, route (concat), shortcut, maxpool and upsample: the final bias lands
    where OpenCV reads it only if every earlier layer's parameter count is right."""
    cfg_text = """[net]
width=64
height=64
channels=3

[convolutional]
batch_normalize=1
filters=4
size=3
stride=2
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
filters=4
size=1
stride=1
pad=1
activation=linear

[shortcut]
from=-2
activation=linear

[route]
layers=-1,-3

[upsample]
stride=2

[convolutional]
filters=8
size=1
stride=16
pad=0
activation=linear

[yolo]
mask=0
anchors=16,24
classes=3
num=1
"""
    # conv1: 4 bias + 3*4 bn + 4*3*3*3 weights; conv2: 4 + 4*4; route gives 8 channels; conv3: 8 + 8*8
    params = (
        [0.0] * 4
        + [1.0] * 4
        + [0.0] * 4
        + [1.0] * 4
        + [0.0] * 108
        + [0.0] * 4
        + [0.0] * 16
        + [0.0, 0.0, 0.0, 0.0, 3.0, 2.0, -3.0, -3.0]
        + [0.0] * 64
    )
    cfg, weights = _darknet_files(tmp_path, cfg_text, params)
    assert darknet_weights_bytes(read_darknet_cfg(cfg)) == 20 + 4 * len(params)
    dets = YoloDnnDetector(weights, NAMES, config=cfg, conf_threshold=0.5).detect(np.zeros((64, 64, 3), np.uint8))
    assert len(dets) == 4 and all(d.label == "roller" for d in dets)
    assert dets[0].score == pytest.approx(1 / (1 + np.exp(-3.0)) / (1 + np.exp(-2.0)), abs=1e-5)


def test_model_file_problems_name_the_file(tmp_path):
    bias = [0.0] * 8
    cfg, weights = _darknet_files(tmp_path, TINY_CFG, bias + [0.0] * 24)
    with pytest.raises(ObjectDetectorError, match=r"missing\.weights: YOLO model file not found"):
        YoloDnnDetector(tmp_path / "missing.weights", NAMES, config=cfg)
    with pytest.raises(ObjectDetectorError, match=r"need their \.cfg file \(config=\.\.\., or a net\.cfg beside"):
        YoloDnnDetector(weights, NAMES)
    weights.with_name("net.cfg").write_text(TINY_CFG)
    assert YoloDnnDetector(weights, NAMES).input_size == (64, 64)  # the .cfg beside the weights
    truncated = tmp_path / "cut.weights"
    truncated.write_bytes(weights.read_bytes()[:60])
    with pytest.raises(ObjectDetectorError, match=r"cut\.weights: 60 bytes, but model\.cfg needs 148"):
        YoloDnnDetector(truncated, NAMES, config=cfg)
    bad_cfg = tmp_path / "bad.cfg"
    bad_cfg.write_text("[net]\nwidth=64\nthis is not darknet\n")
    with pytest.raises(ObjectDetectorError, match=r"bad\.cfg line 3"):
        YoloDnnDetector(weights, NAMES, config=bad_cfg)
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ObjectDetectorError, match=r"corrupt\.onnx: OpenCV cannot read it as an ONNX model"):
        YoloDnnDetector(corrupt, NAMES)
    with pytest.raises(ObjectDetectorError, match=r"\.pt"):
        (tmp_path / "model.pt").write_bytes(b"x")
        YoloDnnDetector(tmp_path / "model.pt", NAMES)
    with pytest.raises(ObjectDetectorError, match="rows have 8 values but 2 class names"):
        YoloDnnDetector(weights, ["a", "b"], config=cfg).detect(np.zeros((64, 64, 3), np.uint8))


def test_class_names_files(tmp_path):
    (tmp_path / "obj.names").write_text("roller\n\nshunt_bracket\n")
    assert read_class_names(tmp_path / "obj.names") == ["roller", "shunt_bracket"]
    (tmp_path / "data.yaml").write_text("names: [a, b]\n")
    assert read_class_names(tmp_path / "data.yaml") == ["a", "b"]
    (tmp_path / "gap.yaml").write_text("names: {0: a, 2: b}\n")
    with pytest.raises(ObjectDetectorError, match="gap.yaml"):
        read_class_names(tmp_path / "gap.yaml")
    with pytest.raises(ObjectDetectorError, match="not found"):
        read_class_names(tmp_path / "none.names")


# ----------------------------------------------------------------------------- detection files

DARKNET_JSON = """[
{
 "frame_id":1, 
 "filename":"frames/img_000000.jpg", 
 "objects": [ 
  {"class_id":0, "name":"roller", "relative_coordinates":{"center_x":0.250000, "center_y":0.500000, "width":0.100000, "height":0.200000}, "confidence":0.973012}, 
  {"class_id":2, "name":"shunt", "relative_coordinates":{"center_x":0.500000, "center_y":0.500000, "width":0.050000, "height":0.050000}, "confidence":0.611000}
 ] 
}, 
{
 "frame_id":2, 
 "filename":"frames/img_000001.jpg", 
 "objects": [ 
 ] 
}, 
{
 "frame_id":3, 
 "filename":"frames/img_000002.jpg", 
 "objects": [ 
  {"class_id":1, "name":"labyrinth_hanger", "relative_coordinates":{"center_x":0.800000, "center_y":0.200000, "width":0.100000, "height":0.100000}, "confidence":0.880000}
 ] 
}
]
"""  # noqa: E501 (the layout of darknet -out result.json verbatim, long lines and trailing blanks included)


def test_darknet_json_gives_pixel_boxes_per_recording_frame(tmp_path):
    path = tmp_path / "result.json"
    path.write_text(DARKNET_JSON)
    det = read_darknet_json(path, (1920, 1080), class_map={"shunt": "shunt_bracket"})
    assert isinstance(det, FrameDetections) and det.frames == [0, 1, 2]
    f0 = det.detections_at(0)
    assert [d.label for d in f0] == ["roller", "shunt_bracket"]
    assert f0[0].score == pytest.approx(0.973012)
    np.testing.assert_allclose(f0[0].box, (0.2 * 1920, 0.4 * 1080, 0.1 * 1920, 0.2 * 1080))
    assert det.detections_at(1) == []
    with pytest.raises(DetectionFileError, match=r"result\.json: no entry for recording frame 7 .*0\.\.2"):
        det.detections_at(7)
    by_name = read_darknet_json(path, (1920, 1080), frame_from="filename")
    assert by_name.frames == [0, 1, 2] and by_name.detections_at(2)[0].label == "labyrinth_hanger"


@pytest.mark.parametrize(
    "old, new, line, message",
    [
        ('"confidence":0.880000', '"confidence":88.0', 20, "confidence 88.0"),
        ('"width":0.100000, "height":0.100000}', '"width":-0.1, "height":0.1}', 20, "not a normalised"),
        ('"frame_id":2,', '"frame_id":"two",', 11, "'frame_id' is 'two'"),
        ('"frame_id":3,', '"frame_id":1,', 17, "frame 0 already came from .* line 3"),
        ('"center_y":0.200000, ', "", 20, "lacks 'center_y'"),
    ],
)
def test_darknet_json_errors_name_file_and_line(tmp_path, old, new, line, message):
    path = tmp_path / "result.json"
    assert old in DARKNET_JSON
    path.write_text(DARKNET_JSON.replace(old, new))
    with pytest.raises(DetectionFileError, match=rf"result\.json line {line} .*{message}"):
        read_darknet_json(path, (1920, 1080))


def test_darknet_json_that_is_not_json_names_the_line(tmp_path):
    path = tmp_path / "result.json"
    path.write_text(DARKNET_JSON[:400])
    with pytest.raises(DetectionFileError, match=r"result\.json line \d+: not valid JSON"):
        read_darknet_json(path, (1920, 1080))


def test_yolo_txt_folder(tmp_path):
    folder = tmp_path / "labels"
    folder.mkdir()
    (folder / "take3_1.txt").write_text("0 0.5 0.5 0.25 0.5 0.91\n2 0.1 0.1 0.1 0.1 0.3\n")
    (folder / "take3_3.txt").write_text("1 0.5 0.5 0.5 0.5\n")  # a hand label: no confidence
    det = read_yolo_txt(folder, NAMES, (640, 480), first_number=1)
    assert det.frames == [0, 2]
    assert [(d.label, d.score) for d in det.detections_at(0)] == [("roller", 0.91), ("shunt_bracket", 0.3)]
    np.testing.assert_allclose(det.detections_at(0)[0].box, (240, 120, 160, 240))
    assert det.detections_at(1) == []  # Ultralytics writes no file then
    assert det.detections_at(2)[0].score == 1.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("0 0.5 0.5 0.25\n", "4 fields"),
        ("0 0.5 0.5 0.25 0.5 0.9\n7 0.5 0.5 0.1 0.1 0.9\n", "line 2: class 7"),
        ("x 0.5 0.5 0.25 0.5\n", "line 1: 'x 0.5"),
        ("0 0.5 0.5 0.25 0.5 1.7\n", "confidence 1.7"),
    ],
)
def test_yolo_txt_errors_name_file_and_line(tmp_path, text, message):
    (tmp_path / "f_0.txt").write_text(text)
    with pytest.raises(DetectionFileError, match=rf"f_0\.txt .*{message}"):
        read_yolo_txt(tmp_path, NAMES, (640, 480))


# ----------------------------------------------------------------------------- colour markers


def test_marker_colours_match_their_own_ranges_only_and_cover_both_tasks():
    cfg = load_marker_config("synthetic")
    markers = {m.piece: m for m in cfg["markers"]}
    for spec in (ECH, CCD):
        pieces = spec["work_pieces"]
        assert set(pieces) <= set(markers)
        det = ColourMarkerDetector(cfg, pieces=pieces)
        for piece in pieces:
            for shade in (1.0, 0.6):
                bgr = np.uint8([[[round(v * shade) for v in markers[piece].bgr]]])
                hits = [p for p, mask in det.masks(bgr).items() if mask[0, 0]]
                assert hits == [piece], (piece, shade, hits)


def test_marker_blobs_from_the_candidate_pixels_are_those_of_the_whole_masks():
    """detect traces each piece's blobs from the pixels one inRange over the ranges' box lets through,
    in the box around them: the same contours, in the same order, as findContours on `masks`, on
    rendered frames of both tasks, on noise (every hue, blobs everywhere) and at the image's edges."""
    from har_utils.capture.sources import SyntheticRGBDSource

    det = ColourMarkerDetector("synthetic")
    images = [SyntheticRGBDSource(t, seed=1, size=(640, 480)).frame(k).color for t in ("ech", "ccd") for k in (0, 90)]
    images.append(np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8))
    edges = np.zeros((480, 640, 3), np.uint8)
    edges[:5, :9], edges[-3:, -4:], edges[200:203, :2], edges[7:9, 7:9] = (
        (0, 0, 255),
        (0, 255, 0),
        (255, 0, 0),
        (0, 0, 255),
    )
    images.append(edges)
    traced = 0
    for image in images:
        pixels = det._piece_pixels(image)
        for piece, mask in det.masks(image).items():
            whole, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            boxed = det._blob_outlines(pixels[piece], mask.shape)
            assert len(whole) == len(boxed), piece
            for a, b in zip(whole, boxed):
                np.testing.assert_array_equal(a, b)
            traced += len(whole)
    assert traced > 1000
    assert [d.label for d in det.detect(edges)] == ["roller", "shunt_bracket"]  # 45 and 12 px; the rest < 9 px


def _scene(rng):
    img = rng.integers(60, 120, size=(480, 640, 3)).astype(np.uint8)  # grey textured background
    cv2.rectangle(img, (300, 50), (360, 200), (120, 160, 210), -1)  # skin-like tone
    cv2.rectangle(img, (0, 400), (640, 480), (200, 200, 200), -1)  # a white table edge
    return img


def test_colour_markers_find_each_piece_with_a_box_and_a_confident_score():
    rng = np.random.default_rng(0)
    img = _scene(rng)
    cfg = load_marker_config("synthetic")
    colour = {m.piece: tuple(int(v) for v in m.bgr) for m in cfg["markers"]}
    cv2.rectangle(img, (50, 60), (89, 89), colour["roller"], -1)  # 40x30 box
    cv2.rectangle(img, (560, 60), (589, 89), colour["roller"], -1)  # the second roller
    quad = np.array([[200, 300], [250, 280], [270, 330], [215, 350]])  # a box seen at an angle
    cv2.fillConvexPoly(img, quad, colour["labyrinth_hanger"])
    cv2.rectangle(img, (400, 250), (439, 289), tuple(int(v * 0.6) for v in colour["bumper_bracket"]), -1)  # in shade
    covered = (480, 120, 40, 40)
    cv2.rectangle(img, (480, 120), (519, 159), colour["shunt_bracket"], -1)
    cv2.rectangle(img, (480, 130), (505, 145), (120, 160, 210), -1)  # a hand over it
    speckle = rng.integers(0, 480, size=(40, 2))
    img[speckle[:, 0] // 2 + 200, speckle[:, 1] + 100] = colour["anti_opening_device"]  # scattered pixels
    det = ColourMarkerDetector(cfg, pieces=ECH["work_pieces"])
    assert det.name == "colour-markers:synthetic"
    dets = det.detect(img)
    by = {}
    for d in dets:
        by.setdefault(d.label, []).append(d)
    assert sorted(by) == ["bumper_bracket", "labyrinth_hanger", "roller", "shunt_bracket"]
    assert len(by["roller"]) == 2 and all(d.score > 0.95 for d in by["roller"])
    np.testing.assert_allclose(sorted(d.box for d in by["roller"])[0], (50, 60, 40, 30), atol=1)
    assert by["labyrinth_hanger"][0].score > 0.9
    np.testing.assert_allclose(by["labyrinth_hanger"][0].box, (200, 280, 71, 71), atol=1)
    assert by["bumper_bracket"][0].score > 0.9
    assert by["shunt_bracket"][0].score < 0.85 < by["roller"][0].score  # partly covered: not accepted
    np.testing.assert_allclose(by["shunt_bracket"][0].box, covered, atol=1)
    p = presence(dets, ECH["work_pieces"], ECH["object_threshold"])
    assert p["anti_opening_device"] == 0 and p["shunt_bracket"] == 0 and p["roller"] > 0.95


def test_blobs_near_the_noise_floor_score_lower_than_clear_ones():
    img = np.zeros((480, 640, 3), np.uint8)
    cv2.rectangle(img, (10, 10), (13, 13), (0, 0, 255), -1)  # 4x4 = 16 px: above min_area (9 px), below full_area
    cv2.rectangle(img, (30, 10), (34, 14), (0, 0, 255), -1)  # 5x5 = 25 px
    cv2.rectangle(img, (100, 10), (139, 49), (0, 0, 255), -1)
    cv2.rectangle(img, (200, 10), (201, 11), (0, 0, 255), -1)  # 2x2: noise, dropped
    d = sorted(ColourMarkerDetector(pieces=["roller"]).detect(img), key=lambda d: d.box[0])
    assert [b.box[2] for b in d] == [4, 5, 40]
    lo, hi = 0.00003 * 640 * 480, 0.0001 * 640 * 480  # min_area, full_area in pixels
    np.testing.assert_allclose([b.score for b in d], [(16 - lo) / (hi - lo), (25 - lo) / (hi - lo), 1], atol=1e-6)


def test_marker_config_errors_name_the_file_and_key(tmp_path):
    with open(load_marker_config("synthetic")["source"]) as f:  # closed: no ResourceWarning
        base = yaml.safe_load(f)
    bad = dict(base, pieces={"roller": {"bgr": [0, 0, 255], "hsv": [[[10, 0, 0], [5, 255, 255]]]}})
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(MarkerConfigError, match=r"bad\.yaml: key 'pieces\.roller\.hsv'"):
        load_marker_config(tmp_path / "bad.yaml")
    (tmp_path / "area.yaml").write_text(yaml.safe_dump(dict(base, min_area=5)))
    with pytest.raises(MarkerConfigError, match="'min_area'"):
        load_marker_config(tmp_path / "area.yaml")
    with pytest.raises(ObjectDetectorError, match=r"no colour for work pieces \['gearbox'\]"):
        ColourMarkerDetector("synthetic", pieces=["roller", "gearbox"])
    with pytest.raises(MarkerConfigError, match="not found"):
        load_marker_config(tmp_path / "none.yaml")


def test_colour_markers_on_real_photographs_stay_in_the_image(shared_data):
    photos = sorted((shared_data / "images").glob("*.jpg"))
    if not photos:
        pytest.skip("no photographs in the shared data folder")
    det = ColourMarkerDetector(pieces=ECH["work_pieces"] + CCD["work_pieces"])
    for path in photos:
        img = cv2.imread(str(path))
        h, w = img.shape[:2]
        for d in det.detect(img):
            x, y, bw, bh = d.box
            assert 0 <= d.score <= 1 and 0 <= x and 0 <= y and x + bw <= w and y + bh <= h


def test_object_sources_by_name(tmp_path):
    assert open_object_source("none") is None and open_object_source("") is None
    m = open_object_source("markers", pieces=ECH["work_pieces"])
    assert isinstance(m, ColourMarkerDetector) and [s.piece for s in m.markers] == ECH["work_pieces"]
    cfg, weights = _darknet_files(tmp_path, TINY_CFG, [0.0] * 32)
    (tmp_path / "obj.names").write_text("\n".join(NAMES))
    y = open_object_source(f"yolo:{weights}?names={tmp_path / 'obj.names'}&config={cfg}&conf=0.6")
    assert isinstance(y, YoloDnnDetector) and y.conf_threshold == 0.6 and y.names == NAMES
    (tmp_path / "result.json").write_text(DARKNET_JSON)
    assert open_object_source(f"darknet-json:{tmp_path / 'result.json'}", image_size=(640, 480)).frames == [0, 1, 2]
    with pytest.raises(ValueError, match="image size"):
        open_object_source(f"darknet-json:{tmp_path / 'result.json'}")
    with pytest.raises(ValueError, match=r"names=FILE"):
        open_object_source(f"yolo:{weights}")
    with pytest.raises(ValueError, match=r"'markers\?colour=red': unknown option 'colour'; allowed: none"):
        open_object_source("markers?colour=red")
    with pytest.raises(ValueError, match="unknown object source"):
        open_object_source("sam2:model.pt")
    # the live command's old form is refused with the one grammar's spelling of it
    with pytest.raises(ValueError, match=r"yolo:MODEL,NAMES is the old form; write yolo:m\.onnx\?names=obj\.names"):
        open_object_source("yolo:m.onnx,obj.names")
