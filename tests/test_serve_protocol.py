"""The wire format: numpy arrays round-trip exactly, and every kind of bad frame is a ProtocolError with its code."""

import msgpack
import numpy as np
import pytest

pytest.importorskip("msgpack")

from tempovla.serve.protocol import PROTOCOL_VERSION, ProtocolError, error_message, infer_request, pack, unpack


@pytest.mark.parametrize("dtype", ["float32", "float64", "uint8", "int64", "bool", ">f4"])
def test_arrays_round_trip_bit_exactly(dtype):
    rng = np.random.default_rng(0)
    arr = (rng.standard_normal((3, 4, 2)) * 100).astype(dtype)
    out = unpack(pack({"type": "x", "a": arr, "nested": {"b": arr[0]}}))
    assert out["v"] == PROTOCOL_VERSION
    np.testing.assert_array_equal(out["a"], arr)
    np.testing.assert_array_equal(out["nested"]["b"], arr[0])
    assert out["a"].flags.writeable  # a received array is the caller's to modify


def test_object_arrays_are_refused_both_ways():
    with pytest.raises(TypeError, match="dtype object"):
        pack({"type": "x", "a": np.array([object()])})
    forged = msgpack.packb(
        {"v": PROTOCOL_VERSION, "type": "x", "a": {"__nd__": 1, "dtype": "|O", "shape": [1], "data": b"\0" * 8}}
    )
    with pytest.raises(ProtocolError) as err:
        unpack(forged)
    assert err.value.code == "bad_frame"


@pytest.mark.parametrize(
    ("frame", "code"),
    [
        ("a text frame", "bad_frame"),
        (b"\xc1\xff\x00garbage", "bad_frame"),
        (msgpack.packb([1, 2, 3]), "bad_frame"),
        (msgpack.packb({"v": PROTOCOL_VERSION + 1, "type": "infer"}), "bad_version"),
        (msgpack.packb({"type": "infer"}), "bad_version"),
        (msgpack.packb({"v": PROTOCOL_VERSION, "type": 3}), "bad_frame"),
        (
            msgpack.packb(
                {
                    "v": PROTOCOL_VERSION,
                    "type": "x",
                    "a": {"__nd__": 1, "dtype": "<f4", "shape": [4], "data": b"\0" * 15},
                }
            ),
            "bad_frame",
        ),
    ],
)
def test_bad_frames_name_their_fault(frame, code):
    with pytest.raises(ProtocolError) as err:
        unpack(frame)
    assert err.value.code == code
    assert "\n" not in str(err.value)


def test_infer_request_sends_only_what_the_model_reads():
    obs = {
        "state": np.arange(3.0),
        "images/agentview_rgb": np.zeros((2, 2, 3), np.uint8),
        "robot0_joint_pos": np.ones(7),
    }
    msg = unpack(pack(infer_request(7, obs, "pick", 1.25, seed=4)))
    assert set(msg["obs"]) == {"state", "images/agentview_rgb"}
    assert msg["id"] == 7 and msg["speed"] == 1.25 and msg["seed"] == 4 and "num_steps" not in msg


def test_error_messages_are_one_short_line():
    msg = error_message("bad_request", "line one\nline two " + "x" * 1000, 5)
    assert msg["code"] == "bad_request" and msg["id"] == 5
    assert "\n" not in msg["message"] and len(msg["message"]) <= 300
