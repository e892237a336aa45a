"""Specification of the feature command line on a real GelSight Mini recording."""

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from torchrl_airl.tactile import ALL_FEATURES, main, read_video

RECORDING = Path(__file__).resolve().parents[2] / "shared/data/gelsight_mini/press_and_slide.avi"
needs_recording = pytest.mark.skipif(not RECORDING.is_file(), reason=f"{RECORDING} is absent")


@pytest.fixture(scope="module")
def features(tmp_path_factory):
    if not RECORDING.is_file():
        pytest.skip(f"{RECORDING} is absent")
    out = tmp_path_factory.mktemp("cli")
    assert main([str(RECORDING), "--csv", str(out / "f.csv"), "--plot", str(out / "f.png")]) == 0
    return out


@needs_recording
def test_one_row_per_frame_with_the_named_columns(features):
    header = (features / "f.csv").read_text().splitlines()[0]
    assert header == "frame," + ",".join(ALL_FEATURES)
    table = np.loadtxt(features / "f.csv", delimiter=",", skiprows=1)
    assert table.shape == (219, 8)  # the recording's 219 frames (SOURCE.md)
    np.testing.assert_array_equal(table[:, 0], np.arange(219))
    assert (features / "f.png").stat().st_size > 10_000


@needs_recording
def test_sigma_is_near_zero_before_the_first_press_and_large_while_pressed(features):
    table = np.loadtxt(features / "f.csv", delimiter=",", skiprows=1)
    sigma = table[:, 3]
    # Frames 0-50 (2 s) come before the first press; 70-140 are pressed (mean colour change of the
    # frames against frame 0 above 8 levels, measured on the recording).
    before, pressed = sigma[:50], sigma[70:140]
    assert before.max() < 0.01 * np.median(pressed)
    assert np.median(pressed) > 100 * max(before.mean(), 1e-3)
    # The gel shears while pressed and slid: both flow entropies rise from zero.
    assert table[:50, 4:6].max() < 0.5 and np.median(table[70:140, 4:6], axis=0).min() > 2.0


@needs_recording
def test_a_contact_threshold_silences_the_drift_before_the_press(features, tmp_path):
    # Before the press (frames 0-50) the depth proxy's drift sums to a few units, with a
    # centroid that means nothing; --min-sigma 10 reports no contact there and leaves the press.
    assert (
        main([str(RECORDING), "--csv", str(tmp_path / "t.csv"), "--min-sigma", "10", "--quiet"])
        == 0
    )
    table = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1)
    plain = np.loadtxt(features / "f.csv", delimiter=",", skiprows=1)
    assert plain[:50, 3].max() > 1.0 and (plain[:50, 1] != 0.5).any()
    np.testing.assert_array_equal(table[:50, 1:4], np.tile([0.5, 0.5, 0.0], (50, 1)))
    np.testing.assert_array_equal(table[70:140], plain[70:140])


@needs_recording
def test_the_slide_shears_the_gel_one_way_and_then_back(features):
    table = np.loadtxt(features / "f.csv", delimiter=",", skiprows=1)
    shear_x = table[:, 6]
    # Untouched, the markers stay put; slid to and fro while pressed (frames 70-140), their
    # mean displacement along x swings by pixels in both directions (measured: -3.6 to +6.5 px).
    assert np.abs(table[:50, 6:]).max() < 0.1
    assert shear_x[70:140].min() < -2.0 and shear_x[70:140].max() > 2.0


@needs_recording
def test_a_truncated_recording_is_read_with_a_warning_naming_both_counts(tmp_path):
    # A copy cut short after 20 kB: the AVI header still announces the recording's 219 frames,
    # 22 of them decode.
    truncated = tmp_path / "truncated.avi"
    truncated.write_bytes(RECORDING.read_bytes()[:20_000])
    with pytest.warns(UserWarning, match=r"truncated\.avi: decoded 22 frames.* announces 219"):
        frames, fps = read_video(truncated)
    assert len(frames) == 22 and fps == 25.0
    with pytest.warns(UserWarning, match="announces 219"):
        assert main([str(truncated), "--csv", str(tmp_path / "t.csv"), "--quiet"]) == 0
    assert np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1).shape == (22, 8)


@needs_recording
def test_the_complete_recording_reads_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        frames, _ = read_video(RECORDING)
    assert len(frames) == 219


@needs_recording
def test_a_later_reference_frame_has_zero_flow_on_the_recording(tmp_path):
    # Frame 100 is pressed and slid: the flow is measured from it, forward and backward.
    csv = tmp_path / "r.csv"
    assert main([str(RECORDING), "--csv", str(csv), "--reference", "100", "--quiet"]) == 0
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    # Lucas-Kanade from a frame into itself leaves float noise of 1e-9 px at most.
    np.testing.assert_allclose(table[100, 3:], np.zeros(5), atol=1e-6)
    # One frame either side the slide has moved the markers about a pixel, on opposite sides of
    # the reference (measured: shear_x +1.03 and -1.05 px), not by the slide's swing of pixels.
    assert np.abs(table[[99, 101], 6:]).max() < 2.0 and table[99, 6] * table[101, 6] < 0


def test_a_missing_video_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path / "nope.avi"), "--csv", str(tmp_path / "f.csv")]) == 2
    assert "video file not found" in capsys.readouterr().err
    assert not (tmp_path / "f.csv").exists()


def test_an_unreadable_video_is_a_clear_error(tmp_path, capsys):
    bogus = tmp_path / "notes.avi"
    bogus.write_text("not a video")
    assert main([str(bogus), "--csv", str(tmp_path / "f.csv")]) == 2
    assert "cannot read any frame" in capsys.readouterr().err


@needs_recording
def test_a_reference_outside_the_video_is_a_clear_error(tmp_path, capsys):
    assert main([str(RECORDING), "--csv", str(tmp_path / "f.csv"), "--reference", "500"]) == 2
    assert "outside the video" in capsys.readouterr().err


def test_runs_as_a_module(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "torchrl_airl.tactile", str(tmp_path / "x.avi"), "--csv", "o.csv"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "video file not found" in result.stderr
