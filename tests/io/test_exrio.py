"""EXR files with per-pixel variance and metadata (mitsuba_hintegral.io.exrio), atomic writes."""
import os

import numpy as np
import pytest

from mitsuba_hintegral.io import exrio

HALF_EPS = 2.0 ** -11  # relative rounding error bound of float16 (normal range)


def _image(rng, h=12, w=16, scale=1.0):
    return (scale * rng.uniform(0.05, 4.0, size=(h, w, 3))).astype(np.float32)



def test_exr_round_trip_half_and_metadata(tmp_path):
    rng = np.random.default_rng(1)
    mean = _image(rng)
    var = (rng.uniform(1e-9, 1e-6, size=mean.shape)).astype(np.float32)
    meta = {"spp": 4096, "seed": 7, "pass_seeds": [1, 2, 3], "variant": "llvm_ad_rgb",
            "digits": "0123", "json_like": "[1, 2]", "ratio": 0.25, "flag": True, "none": None,
            "nested": {"a": [1.5, "x"]}, "np_int": np.int64(5)}
    path = tmp_path / "img.exr"
    exrio.write_exr(path, exrio.image_channels(mean, var), meta)

    channels, got = exrio.read_exr(path)
    assert set(channels) == {"R", "G", "B", "var.R", "var.G", "var.B"}
    back, back_var = exrio.image_arrays(channels)
    assert back.dtype == np.float32 and back.shape == mean.shape
    assert np.all(np.abs(back - mean) <= HALF_EPS * np.abs(mean))
    np.testing.assert_array_equal(back_var, var)  # variances are stored as float32
    expected = dict(meta, np_int=5)
    assert got == expected


def test_exr_float32_is_exact_and_foreign_exr_reads(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(2)
    mean = _image(rng)
    path = tmp_path / "full.exr"
    exrio.write_exr(path, exrio.image_channels(mean), {"spp": 1}, half=False)
    channels, meta = exrio.read_exr(path)
    np.testing.assert_array_equal(exrio.image_arrays(channels)[0], mean)
    assert exrio.image_arrays(channels)[1] is None and meta == {"spp": 1}

    # A file written by another program (no hintegral.* attributes, extra channels).
    foreign = tmp_path / "foreign.exr"
    OpenEXR.File({"comments": "hello"}, {c: mean[..., i] for i, c in enumerate("RGB")}
                 | {"A": np.ones(mean.shape[:2], np.float32)}).write(str(foreign))
    channels, meta = exrio.read_exr(foreign)
    assert meta == {} and "A" in channels


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    path = tmp_path / "out.exr"
    exrio.write_exr(path, exrio.image_channels(_image(rng)), {"version": "old"})
    old_bytes = path.read_bytes()

    def failing_encode(tmp, header, pixels):
        with open(tmp, "wb") as f:  # a partial file, then the disk "fills up"
            f.write(b"\x76\x2f\x31\x01partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(exrio, "_encode_file", failing_encode)
    with pytest.raises(OSError, match="No space left"):
        exrio.write_exr(path, exrio.image_channels(_image(rng)), {"version": "new"})
    monkeypatch.undo()

    # Invalid input is rejected before anything is written.
    with pytest.raises(ValueError, match="shape"):
        exrio.write_exr(path, {"R": np.zeros((4, 4)), "G": np.zeros((4, 5)),
                               "B": np.zeros((4, 4))})
    with pytest.raises(ValueError, match="metadata 'bad'"):
        exrio.write_exr(path, exrio.image_channels(_image(rng)), {"bad": object()})

    assert path.read_bytes() == old_bytes
    assert exrio.read_exr(path)[1] == {"version": "old"}
    assert sorted(os.listdir(tmp_path)) == ["out.exr"]  # no temporary file left behind


def _write_bad_files(tmp_path):
    """name -> (path, expected message fragment) for every kind of unusable file."""
    rng = np.random.default_rng(4)
    good = tmp_path / "good.exr"
    exrio.write_exr(good, exrio.image_channels(_image(rng, 64, 64)), half=False)
    data = good.read_bytes()
    cases = {"missing": (tmp_path / "missing.exr", "no such file")}
    (tmp_path / "empty.exr").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.exr", "not an OpenEXR file")
    (tmp_path / "text.exr").write_text("P3\n1 1\n255\n0 0 0\n")
    cases["text"] = (tmp_path / "text.exr", "not an OpenEXR file")
    (tmp_path / "header_only.exr").write_bytes(data[:120])
    cases["cut in header"] = (tmp_path / "header_only.exr", "corrupt or truncated")
    (tmp_path / "truncated.exr").write_bytes(data[: len(data) // 2])
    cases["cut in pixels"] = (tmp_path / "truncated.exr", "corrupt or truncated")
    (tmp_path / "dir.exr").mkdir()
    cases["directory"] = (tmp_path / "dir.exr", "is a directory")
    exrio.write_exr(tmp_path / "gray.exr", {"Y": np.ones((4, 4))})
    cases["no RGB"] = (tmp_path / "gray.exr", "missing channel(s) R, G, B (found: Y)")
    exrio.write_exr(tmp_path / "partvar.exr", {c: np.ones((4, 4)) for c in "RGB"}
                    | {"var.R": np.ones((4, 4))})
    cases["some var"] = (tmp_path / "partvar.exr", "incomplete variance channels")
    return cases


def test_bad_exr_inputs_raise_exr_error(tmp_path, capfd):
    for name, (path, fragment) in _write_bad_files(tmp_path).items():
        with pytest.raises(exrio.ExrError) as info:
            exrio.read_exr(path)
        message = str(info.value)
        assert "\n" not in message, name
        assert message.startswith(str(path)), (name, message)
        assert fragment in message, (name, message)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the OpenEXR library's own chatter is captured
