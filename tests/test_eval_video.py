import numpy as np
import pytest

imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("imageio_ffmpeg")

from tempovla.eval.video import write_video  # noqa: E402


def test_write_video_round_trips_the_frames_and_leaves_no_temporary(tmp_path):
    frames = [np.full((32, 48, 3), 10 * i, np.uint8) for i in range(12)]
    path = write_video(frames, tmp_path / "sub" / "ep.mp4", fps=10)
    assert path.is_file() and not list(path.parent.glob(".*tmp*"))
    reader = imageio.get_reader(path, format="FFMPEG")
    assert reader.count_frames() == 12
    back = [reader.get_data(i) for i in range(12)]  # (iterating the reader raises MemoryError under pytest)
    assert back[0].shape == (32, 48, 3)
    # lossy codec, but flat grey frames come back within a few levels
    assert abs(float(back[5].mean()) - 50.0) < 4.0


@pytest.mark.parametrize(
    ("frames", "message"),
    [([], "no frames"), ([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9, 3), np.uint8)], "one size")],
)
def test_bad_frames_are_one_line_errors(tmp_path, frames, message):
    with pytest.raises(ValueError, match=message):
        write_video(frames, tmp_path / "x.mp4")
    assert not list(tmp_path.iterdir())
