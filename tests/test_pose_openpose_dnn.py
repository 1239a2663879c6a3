"""OpenPose COCO grouping on generated maps, and the OpenCV DNN path on tiny generated Caffe nets.

The maps are rendered the way OpenPose's training targets are made: a Gaussian peak per joint in
its heat map, the unit vector A->B on every pixel within a few pixels of a limb in that limb's two
PAF channels (averaged where limbs of different people overlap). The real weights are not here;
the Caffe nets built below only exercise reading, forward and shape handling, they are no model.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from har_utils.core.skeleton import COCO18_JOINTS, JOINT_INDEX
from har_utils.perception.pose_openpose_dnn import (
    CAFFEMODEL,
    N_MAPS,
    PAF_LIMBS,
    PROTOTXT,
    OpenPoseDnnBackend,
    OpenPoseDnnError,
    OpenPoseModelMissing,
    PafParams,
    find_peaks,
    match_limb,
    parse_openpose_output,
    score_limb,
)

# Two people in a 640 x 480 image (x, y pixels). A faces the camera with the left arm stretched
# towards B; B faces away (no face joints) and reaches back so that B's left wrist lies NEARER to
# A's left elbow than A's own left wrist does: grouping by distance would join them, PAFs must not.
PERSON_A = {
    "nose": (160.3, 80.6),
    "neck": (160.8, 120.2),
    "r_shoulder": (130.4, 124.1),
    "r_elbow": (120.7, 180.5),
    "r_wrist": (116.2, 236.8),
    "l_shoulder": (190.6, 124.3),
    "l_elbow": (230.2, 150.4),
    "l_wrist": (280.5, 160.2),
    "r_hip": (140.1, 250.7),
    "r_knee": (140.5, 330.2),
    "r_ankle": (140.9, 410.6),
    "l_hip": (180.3, 250.4),
    "l_knee": (180.6, 330.9),
    "l_ankle": (180.2, 410.3),
    "r_eye": (152.4, 72.2),
    "l_eye": (168.5, 72.7),
    "r_ear": (142.6, 76.1),
    "l_ear": (178.2, 76.4),
}
PERSON_B = {
    "neck": (450.2, 130.6),
    "l_shoulder": (422.5, 134.2),
    "l_elbow": (350.3, 160.8),
    "l_wrist": (256.4, 184.1),
    "r_shoulder": (478.6, 134.5),
    "r_elbow": (490.2, 190.3),
    "r_wrist": (494.8, 246.5),
    "l_hip": (432.7, 256.2),
    "l_knee": (432.2, 336.5),
    "l_ankle": (432.9, 416.1),
    "r_hip": (468.4, 256.8),
    "r_knee": (468.1, 336.2),
    "r_ankle": (468.6, 416.7),
}
IMAGE = (640, 480)
MAP_SCALE = 2  # maps at half the image resolution, like the network's upsampled output


def to_map(xy, scale=MAP_SCALE):
    """Image pixel centres -> map pixel centres (inverse of parse_openpose_output's mapping)."""
    return (np.asarray(xy, dtype=float) + 0.5) / scale - 0.5


def render_maps(people, shape, peak_sigma=2.0, limb_width=2.5, amplitude=None):
    """(57, h, w) OpenPose COCO maps for people given as {joint: (x, y) in map pixels}."""
    h, w = shape
    maps = np.zeros((N_MAPS, h, w))
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    for k, person in enumerate(people):
        amp = 1.0 if amplitude is None else amplitude[k]
        for name, (x, y) in person.items():
            j = JOINT_INDEX[name]
            maps[j] = np.maximum(maps[j], amp * np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * peak_sigma**2)))
    maps[18] = 1.0 - maps[:18].max(axis=0)
    for limb in PAF_LIMBS:
        a_name, b_name = COCO18_JOINTS[limb.a], COCO18_JOINTS[limb.b]
        count = np.zeros((h, w))
        for person in people:
            if a_name not in person or b_name not in person:
                continue
            a, b = np.array(person[a_name]), np.array(person[b_name])
            length = np.linalg.norm(b - a)
            u = (b - a) / length
            along = (xs - a[0]) * u[0] + (ys - a[1]) * u[1]
            across = np.abs((xs - a[0]) * u[1] - (ys - a[1]) * u[0])
            on = (along >= -limb_width) & (along <= length + limb_width) & (across <= limb_width)
            maps[limb.paf_x][on] += u[0]
            maps[limb.paf_y][on] += u[1]
            count += on
        maps[limb.paf_x] /= np.maximum(count, 1)
        maps[limb.paf_y] /= np.maximum(count, 1)
    return maps


def in_map(person, scale=MAP_SCALE):
    return {name: tuple(to_map(xy, scale)) for name, xy in person.items()}


def joints_of(result_person):
    return {name: result_person[j] for j, name in enumerate(COCO18_JOINTS)}


@pytest.fixture(scope="module")
def two_people():
    h, w = IMAGE[1] // MAP_SCALE, IMAGE[0] // MAP_SCALE
    maps = render_maps([in_map(PERSON_A), in_map(PERSON_B)], (h, w), amplitude=[1.0, 0.8])
    return maps, parse_openpose_output(maps, IMAGE)


def test_trap_is_real():
    # The set-up only proves something if B's wrist is the nearer candidate for A's elbow.
    a_elbow, a_wrist, b_wrist = (
        np.array(PERSON_A["l_elbow"]),
        np.array(PERSON_A["l_wrist"]),
        np.array(PERSON_B["l_wrist"]),
    )
    assert np.linalg.norm(b_wrist - a_elbow) < np.linalg.norm(a_wrist - a_elbow)


def test_two_people_recovered_with_their_own_joints(two_people):
    _, people = two_people
    assert people.shape == (2, 18, 3)
    # Ordered by total score: A has more joints and stronger peaks.
    for found, truth, amp in ((people[0], PERSON_A, 1.0), (people[1], PERSON_B, 0.8)):
        for name, (x, y, conf) in joints_of(found).items():
            if name in truth:
                assert np.hypot(x - truth[name][0], y - truth[name][1]) < 1.5, name
                assert conf == pytest.approx(amp, abs=0.1), name
            else:
                assert np.isnan(x) and np.isnan(y) and conf == 0.0, name


def test_no_limb_joins_two_people(two_people):
    _, people = two_people
    truth = [PERSON_A, PERSON_B]
    for found in people:
        owners = set()
        for name, (x, y, _) in joints_of(found).items():
            if np.isnan(x):
                continue
            dists = [np.hypot(x - t[name][0], y - t[name][1]) if name in t else np.inf for t in truth]
            owners.add(int(np.argmin(dists)))
        assert len(owners) == 1


def test_coordinates_follow_image_size(two_people):
    maps, people = two_people
    doubled = parse_openpose_output(maps, (2 * IMAGE[0], 2 * IMAGE[1]))
    present = ~np.isnan(people[..., 0])
    # Pixel centres: x' + 0.5 = 2 (x + 0.5).
    np.testing.assert_allclose(doubled[..., :2][present], 2 * (people[..., :2][present] + 0.5) - 0.5, atol=1e-9)
    np.testing.assert_array_equal(doubled[..., 2], people[..., 2])


def test_small_fragments_are_dropped_by_min_parts():
    h, w = IMAGE[1] // MAP_SCALE, IMAGE[0] // MAP_SCALE
    arm = {k: PERSON_A[k] for k in ("r_shoulder", "r_elbow", "r_wrist")}
    maps = render_maps([in_map(arm)], (h, w))
    assert parse_openpose_output(maps, IMAGE).shape == (0, 18, 3)
    kept = parse_openpose_output(maps, IMAGE, PafParams(min_parts=3))
    assert kept.shape == (1, 18, 3)
    assert np.isfinite(kept[0, [JOINT_INDEX["r_shoulder"], JOINT_INDEX["r_elbow"], JOINT_INDEX["r_wrist"]], 0]).all()


def test_empty_maps_give_nobody():
    assert parse_openpose_output(np.zeros((N_MAPS, 46, 62)), IMAGE).shape == (0, 18, 3)


@pytest.mark.parametrize("shape", [(44, 46, 62), (57, 46), (78, 46, 62), (57, 1, 62)])
def test_wrong_maps_are_refused(shape):
    with pytest.raises(OpenPoseDnnError, match="shape|small"):
        parse_openpose_output(np.zeros(shape), IMAGE)


def test_non_finite_maps_are_refused():
    maps = np.zeros((N_MAPS, 46, 62))
    maps[40, 3, 3] = np.nan
    with pytest.raises(OpenPoseDnnError, match="NaN"):
        parse_openpose_output(maps, IMAGE)


def test_peaks_subpixel_and_flat_tops():
    h, w = 40, 50
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    heat = np.zeros((18, h, w))
    heat[0] = np.exp(-((xs - 10.3) ** 2 + (ys - 20.6) ** 2) / 8) + 0.7 * np.exp(-((xs - 35) ** 2 + (ys - 8) ** 2) / 8)
    heat[1, 5:7, 5:7] = 0.5  # a flat 2x2 top: one peak, not four
    peaks = find_peaks(heat, PafParams(peak_sigma=0))
    assert peaks[0].shape == (2, 3)
    assert peaks[0][0, :2] == pytest.approx((10.3, 20.6), abs=0.01)  # strongest first, refined
    assert peaks[0][1, :2] == pytest.approx((35, 8), abs=1e-9)
    assert peaks[1].shape == (1, 3)
    assert all(len(p) == 0 for p in peaks[2:])


def test_limb_score_uses_paf_direction_and_distance_prior():
    h, w = 40, 100
    paf_x, paf_y = np.ones((h, w)), np.zeros((h, w))  # a field pointing +x everywhere
    a = np.array([[10.0, 20.0, 1.0]])
    b = np.array([[20.0, 20.0, 1.0], [10.0, 30.0, 1.0], [70.0, 20.0, 1.0], [0.0, 20.0, 1.0]])
    s = score_limb(a, b, paf_x, paf_y)[0]
    assert s[0] == pytest.approx(1.0)  # along the field, shorter than h/2
    assert s[1] == -np.inf and s[3] == -np.inf  # across / against the field
    assert s[2] == pytest.approx(1.0 + 0.5 * h / 60.0 - 1.0)  # 60 px > h/2: prior 0.5 h / 60 - 1


def test_matching_is_greedy_by_score():
    scores = np.array([[0.9, 0.8], [0.85, -np.inf]])
    np.testing.assert_allclose(match_limb(scores), [[0, 0, 0.9]])
    np.testing.assert_allclose(match_limb(np.array([[0.2, 0.9], [0.8, 0.1]])), [[0, 1, 0.9], [1, 0, 0.8]])
    assert match_limb(np.full((2, 3), -np.inf)).shape == (0, 3)


# ----------------------------------------------------------------------------- network path


def test_missing_model_files_name_path_and_source(tmp_path):
    with pytest.raises(OpenPoseModelMissing) as err:
        OpenPoseDnnBackend.from_folder(tmp_path)
    message = str(err.value)
    assert str(tmp_path / PROTOTXT) in message and "getModels.sh" in message and CAFFEMODEL in message
    (tmp_path / PROTOTXT).write_text("name: 'x'\n")
    with pytest.raises(OpenPoseModelMissing, match=str(tmp_path / CAFFEMODEL)):
        OpenPoseDnnBackend.from_folder(tmp_path)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited protobuf field."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _blob(array: np.ndarray) -> bytes:
    """caffe.BlobProto: shape (field 7, BlobShape.dim = 1, packed int64), data (field 5, packed float)."""
    shape = _field(1, b"".join(_varint(d) for d in array.shape))
    return _field(7, shape) + _field(5, struct.pack(f"<{array.size}f", *array.astype(np.float32).ravel()))


def write_tiny_caffe(folder, weights: np.ndarray, bias: np.ndarray):
    """One 8x8 stride-8 convolution from the image to len(bias) maps, saved as OpenPose's two file names.
    caffemodel = caffe.NetParameter with one LayerParameter (field 100: name 1, type 2, blobs 7)."""
    n_out = len(bias)
    (folder / PROTOTXT).write_text(
        'name: "tiny_shape_test"\n'
        'layer { name: "image" type: "Input" top: "image" input_param { shape { dim: 1 dim: 3 dim: 368 dim: 368 } } }\n'
        'layer { name: "maps" type: "Convolution" bottom: "image" top: "maps"\n'
        f"  convolution_param {{ num_output: {n_out} kernel_size: 8 stride: 8 }} }}\n"
    )
    layer = _field(1, b"maps") + _field(2, b"Convolution") + _field(7, _blob(weights)) + _field(7, _blob(bias))
    (folder / CAFFEMODEL).write_bytes(_field(100, layer))
    return folder


def test_network_maps_keep_channel_order_and_input_size(tmp_path):
    # Zero weights and bias c / 100: channel c of the output is the constant c / 100.
    bias = np.arange(N_MAPS) / 100.0
    backend = OpenPoseDnnBackend.from_folder(write_tiny_caffe(tmp_path, np.zeros((N_MAPS, 3, 8, 8)), bias))
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    maps = backend.net_maps(image)
    assert backend.input_size((640, 480)) == (488, 368)  # 368 high, width a multiple of 8
    assert maps.shape == (N_MAPS, 368, 488) and maps.dtype == np.float32
    # Per-channel extremes (assert_allclose on 10 M values takes seconds).
    np.testing.assert_allclose(maps.min(axis=(1, 2)), bias, atol=1e-5)
    np.testing.assert_allclose(maps.max(axis=(1, 2)), bias, atol=1e-5)


def test_network_estimate_end_to_end_with_random_weights(tmp_path):
    rng = np.random.default_rng(1)
    backend = OpenPoseDnnBackend.from_folder(
        write_tiny_caffe(tmp_path, rng.normal(0, 0.05, (N_MAPS, 3, 8, 8)), rng.normal(0, 0.1, N_MAPS)),
        params=PafParams(min_parts=2, min_mean_score=0.0, min_above_fraction=0.0),
    )
    image = rng.integers(0, 256, (300, 500, 3), dtype=np.uint8)
    people = backend.estimate(image)
    assert people.ndim == 3 and people.shape[1:] == (18, 3)
    missing = np.isnan(people[..., 0])
    assert (np.isnan(people[..., 1]) == missing).all()
    assert (people[..., 2][missing] == 0).all()
    xy = people[..., :2][~missing]
    assert ((xy >= -0.5) & (xy <= np.array([500, 300]) - 0.5)).all()
    assert ((people[..., 2] >= 0) & (people[..., 2] <= 1)).all()


def test_network_with_other_channel_count_is_refused(tmp_path):
    backend = OpenPoseDnnBackend.from_folder(write_tiny_caffe(tmp_path, np.zeros((44, 3, 8, 8)), np.zeros(44)))
    with pytest.raises(OpenPoseDnnError, match=r"\(1, 44, .*MPI"):
        backend.estimate(np.zeros((100, 100, 3), dtype=np.uint8))


def test_unreadable_weights_name_both_files(tmp_path):
    write_tiny_caffe(tmp_path, np.zeros((N_MAPS, 3, 8, 8)), np.zeros(N_MAPS))
    (tmp_path / CAFFEMODEL).write_bytes(b"\x00\xff not a caffemodel")
    with pytest.raises(OpenPoseDnnError, match=CAFFEMODEL):
        OpenPoseDnnBackend.from_folder(tmp_path)


def test_bad_image_is_refused(tmp_path):
    backend = OpenPoseDnnBackend.from_folder(write_tiny_caffe(tmp_path, np.zeros((N_MAPS, 3, 8, 8)), np.zeros(N_MAPS)))
    with pytest.raises(OpenPoseDnnError, match="BGR uint8"):
        backend.estimate(np.zeros((100, 100), dtype=np.uint8))


def test_opencv_has_the_caffe_importer():
    # The project's OpenCV must keep readNetFromCaffe (OpenCV 5 dropped it): guards the lock and extras.
    assert hasattr(cv2.dnn, "readNetFromCaffe"), cv2.__version__
