"""Specification of the tactile feature functions (torchrl_airl.tactile)."""

import numpy as np
import pytest
import torch

from torchrl_airl.tactile import (
    ALL_FEATURES,
    TactileFeatureExtractor,
    depth_from_rgb,
    depth_moments,
    find_markers,
    flow_entropy,
    flow_shear,
    poisson_depth,
    track_markers,
    video_features,
)
from torchrl_airl.tactile.synthetic import contact_depth, marker_grid, render_markers, shear_field


def blob(height=64, width=64, centre=(20.0, 30.0), radius=6.0, depth=1.5):
    return contact_depth(height, width, centre, radius, depth)


class TestDepthMoments:
    def test_centroid_of_a_symmetric_blob_is_its_centre_as_a_fraction(self):
        mu_x, mu_y, _ = depth_moments(blob(centre=(20.0, 30.0)))
        # Pixel j spans [j, j+1): its centre is j + 0.5, so a blob centred on pixel 20 sits at 20.5.
        assert mu_x == pytest.approx(20.5 / 64, abs=1e-5)
        assert mu_y == pytest.approx(30.5 / 64, abs=1e-5)

    @pytest.mark.parametrize("shift", [(5, 0), (0, -7), (11, 9)])
    def test_shifting_the_contact_moves_mu_by_the_shift_over_the_size(self, shift):
        before = depth_moments(blob(height=48, width=80, centre=(30.0, 20.0)))
        after = depth_moments(blob(height=48, width=80, centre=(30.0 + shift[0], 20.0 + shift[1])))
        assert after[0] - before[0] == pytest.approx(shift[0] / 80, abs=1e-5)
        assert after[1] - before[1] == pytest.approx(shift[1] / 48, abs=1e-5)
        assert after[2] == pytest.approx(before[2], rel=1e-5)

    def test_sigma_is_the_depth_sum_and_scales_with_depth(self):
        d = blob()
        assert depth_moments(d)[2] == pytest.approx(float(d.sum()), rel=1e-6)
        assert depth_moments(3.0 * d)[2] == pytest.approx(3.0 * depth_moments(d)[2], rel=1e-6)
        # Scaling the depth leaves the centroid where it is.
        np.testing.assert_allclose(depth_moments(3.0 * d)[:2], depth_moments(d)[:2], atol=1e-6)

    def test_no_contact_gives_zero_sigma_and_the_centre_never_nan(self):
        out = depth_moments(np.zeros((32, 32), np.float32))
        np.testing.assert_array_equal(out, [0.5, 0.5, 0.0])

    def test_a_depth_sum_at_or_below_min_sigma_is_no_contact(self):
        # A real sensor's depth proxy: a speck of noise in a corner is not a contact there.
        speck = np.zeros((32, 32), np.float32)
        speck[0, 0] = 0.05
        np.testing.assert_array_equal(depth_moments(speck, min_sigma=0.1), [0.5, 0.5, 0.0])
        assert depth_moments(speck)[0] < 0.05  # without the threshold: a corner "contact"
        d = blob()
        np.testing.assert_array_equal(depth_moments(d, min_sigma=1.0), depth_moments(d))
        with pytest.raises(ValueError, match="min_sigma"):
            depth_moments(d, min_sigma=-1.0)

    def test_negative_depth_is_clipped_to_zero(self):
        d = blob()
        noisy = d.copy()
        noisy[0:5, 50:60] = -4.0
        np.testing.assert_allclose(depth_moments(noisy), depth_moments(d), rtol=1e-6)

    def test_batched_torch_matches_numpy_per_image(self):
        stack = np.stack([blob(centre=(c, 10.0 + c)) for c in (10.0, 25.0, 40.0)])
        batched = depth_moments(torch.from_numpy(stack).reshape(3, 1, 64, 64))
        assert batched.shape == (3, 1, 3) and batched.dtype == torch.float32
        for i in range(3):
            np.testing.assert_allclose(batched[i, 0].numpy(), depth_moments(stack[i]), rtol=1e-6)

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_nan_or_inf_depth_is_refused(self, bad):
        d = blob()
        d[3, 3] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            depth_moments(d)

    def test_a_depth_without_image_axes_is_refused(self):
        with pytest.raises(ValueError, match=r"\[\.\.\., H, W\]"):
            depth_moments(np.zeros(10))


class TestPoissonDepth:
    @staticmethod
    def surface(height=64, width=72):
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
        # Two smooth bumps that vanish at the rim, like an object pressed into the gel.
        z = 1.0 * np.exp(-((xx - 30) ** 2 + (yy - 30) ** 2) / 120.0)
        z += 0.5 * np.exp(-((xx - 48) ** 2 + (yy - 36) ** 2) / 80.0)
        return z

    def test_dirichlet_round_trip_on_a_smooth_surface(self):
        z = self.surface()
        gy, gx = np.gradient(z)
        rel = np.linalg.norm(poisson_depth(gx, gy) - z) / np.linalg.norm(z)
        assert rel < 1e-2

    def test_neumann_round_trip_up_to_a_constant(self):
        z = self.surface()
        gy, gx = np.gradient(z)
        est = poisson_depth(gx, gy, boundary="neumann")
        rel = np.linalg.norm((est - est.mean()) - (z - z.mean())) / np.linalg.norm(z - z.mean())
        assert rel < 1e-2

    def test_batched_gradients_are_solved_per_image(self):
        z = np.stack([self.surface(), 2.0 * self.surface()])
        gy, gx = np.gradient(z, axis=(-2, -1))
        est = poisson_depth(gx, gy)
        np.testing.assert_allclose(est[1], 2.0 * est[0], rtol=1e-9, atol=1e-12)

    def test_bad_inputs_are_named(self):
        g = np.zeros((8, 8))
        with pytest.raises(ValueError, match="share a shape"):
            poisson_depth(g, np.zeros((8, 9)))
        with pytest.raises(ValueError, match="boundary"):
            poisson_depth(g, g, boundary="periodic")
        bad = g.copy()
        bad[2, 2] = np.nan
        with pytest.raises(ValueError, match="gx contains NaN"):
            poisson_depth(bad, g)


class TestMarkerTracking:
    size = (120, 160)

    @staticmethod
    def inner(points, margin=8):
        # Dots cut by the image border have no well-defined centre; the gel's rim is masked anyway.
        x, y = points[:, 0], points[:, 1]
        return (x > margin) & (x < 160 - margin) & (y > margin) & (y < 120 - margin)

    def test_find_markers_finds_every_dot_of_a_grid(self):
        centres = marker_grid(*self.size, spacing=12.0)
        found = find_markers(render_markers(*self.size, centres))
        assert len(found) == len(centres)
        # Each true centre has a detection within half a pixel.
        dist = np.linalg.norm(found[:, None] - centres[None], axis=-1).min(axis=0)
        assert dist.max() < 0.5

    @pytest.mark.parametrize("shift", [(0.3, -0.7), (1.6, 0.4), (-2.5, 2.0)])
    def test_a_known_rigid_shift_is_recovered_within_a_tenth_of_a_pixel(self, shift):
        centres = marker_grid(*self.size, spacing=12.0)
        reference = render_markers(*self.size, centres)
        current = render_markers(*self.size, centres + np.asarray(shift))
        points, flow = track_markers(reference, current)
        inner = self.inner(points)
        assert inner.sum() > 80
        assert np.abs(flow[inner] - np.asarray(shift)).max() < 0.1

    def test_a_known_shear_field_is_recovered_per_marker(self):
        centres = marker_grid(*self.size, spacing=12.0)
        moved = centres + shear_field(centres, (2.0, 0.0), centre=(80, 60), radius=25.0)
        points, flow = track_markers(
            render_markers(*self.size, centres), render_markers(*self.size, moved)
        )
        truth = shear_field(points.astype(np.float64), (2.0, 0.0), centre=(80, 60), radius=25.0)
        inner = self.inner(points)
        assert np.abs(flow[inner] - truth[inner]).max() < 0.1

    def test_rgb_frames_are_accepted_and_sizes_must_match(self):
        grey = render_markers(*self.size, marker_grid(*self.size, 12.0))
        rgb = np.repeat(grey[..., None], 3, axis=-1)
        points, flow = track_markers(rgb, rgb)
        assert points.shape == flow.shape and np.abs(flow).max() < 1e-3
        with pytest.raises(ValueError, match="sizes differ"):
            track_markers(grey, grey[:-1])
        with pytest.raises(ValueError, match=r"\[N, 2\]"):
            track_markers(grey, grey, points=np.zeros((4, 3), np.float32))


class TestImageInput:
    """Every function that takes a gel image reads colour and grey frames alike, as 0-255."""

    size = (60, 80)

    def grey(self):
        return render_markers(*self.size, marker_grid(*self.size, 10.0))

    @staticmethod
    def colour(grey):
        return np.repeat(grey[..., None], 3, axis=-1)

    @pytest.mark.parametrize("bad", [np.nan, np.inf])
    @pytest.mark.parametrize("channels", ["grey", "colour"])
    def test_nan_or_inf_pixels_are_refused(self, bad, channels):
        image = self.grey().astype(np.float32)
        image[20:30, 20:30] = bad
        if channels == "colour":
            image = self.colour(image)
        with pytest.raises(ValueError, match="NaN or inf"):
            find_markers(image)
        with pytest.raises(ValueError, match="current contains NaN"):
            track_markers(self.colour(self.grey()), image)

    def test_colour_values_beyond_255_are_clipped_like_grey_ones(self):
        # A bright float frame: background 300, dots darker. Clipped, the dots stay dark dots;
        # a plain cast to uint8 would wrap the background to 44, darker than the dots.
        bright = self.grey().astype(np.float64) + 100.0
        from_grey = find_markers(bright)
        assert len(from_grey) == len(marker_grid(*self.size, 10.0))
        np.testing.assert_array_equal(find_markers(self.colour(bright)), from_grey)

    @pytest.mark.parametrize("channels", ["grey", "colour"])
    def test_a_float_image_scaled_to_the_unit_range_is_refused(self, channels):
        image = self.grey() / 255.0
        if channels == "colour":
            image = self.colour(image)
        with pytest.raises(ValueError, match="expect 0-255 intensities"):
            find_markers(image)
        extractor = TactileFeatureExtractor(features=("h_x", "h_y"))
        with pytest.raises(ValueError, match="rgb is a float image with all values in"):
            extractor.reset(image)

    def test_float_images_in_0_255_and_an_all_black_one_are_accepted(self):
        grey = self.grey()
        np.testing.assert_array_equal(find_markers(grey.astype(np.float32)), find_markers(grey))
        assert find_markers(np.zeros(self.size, np.float32)).shape == (0, 2)


class TestVideoFeatures:
    size = (120, 160)

    def recording(self, amplitudes):
        """RGB frames of a gel sheared along x by ``amplitudes`` (px), and each frame's field."""
        centres = marker_grid(*self.size, 12.0)
        fields = [shear_field(centres, (a, 0.0), (80, 60), 30.0) for a in amplitudes]
        frames = [
            np.repeat(render_markers(*self.size, centres + f)[..., None], 3, axis=-1)
            for f in fields
        ]
        return frames, fields

    @pytest.mark.parametrize("reference", [0, 5, 9])
    def test_the_reference_row_has_zero_flow_and_others_are_measured_from_it(self, reference):
        # A press that shears the gel step by step, 8 px at its peak: tracking from the reference
        # frame straight to frame 0 would have to follow the whole shear in one jump.
        amplitudes = np.linspace(0.0, 8.0, 10)
        frames, fields = self.recording(amplitudes)
        rows = video_features(frames, reference=reference, progress=False)
        assert rows.shape == (10, len(ALL_FEATURES))
        np.testing.assert_allclose(rows[reference, 2:], np.zeros(len(ALL_FEATURES) - 2), atol=1e-6)
        # Each row's shear is its displacement from the reference frame, in either direction.
        expected = np.array([(f - fields[reference]).mean(0) for f in fields])
        np.testing.assert_allclose(rows[:, 5:], expected, atol=0.1)
        assert rows[0 if reference else 9, 3] > 1.0  # the frame farthest away is sheared

    def test_frames_of_another_size_and_a_reference_outside_are_named(self):
        frames, _ = self.recording([0.0, 1.0, 2.0])
        with pytest.raises(ValueError, match="outside the video's 3 frames"):
            video_features(frames, reference=3, progress=False)
        frames[0] = frames[0][:-1]
        with pytest.raises(ValueError, match="frame 0 has shape"):
            video_features(frames, reference=2, progress=False)


class TestFlowEntropy:
    @staticmethod
    def sheared_flow(amplitude, direction=(1.0, 0.0)):
        centres = marker_grid(120, 160, 12.0)
        return shear_field(centres, amplitude * np.asarray(direction), (80, 60), radius=30.0)

    def test_entropy_grows_with_shear_amplitude(self):
        h = np.array([flow_entropy(self.sheared_flow(a)) for a in (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)])
        assert h[0, 0] == 0.0
        assert np.all(np.diff(h[:, 0]) > 0), h[:, 0]

    def test_shear_along_x_raises_h_x_more_than_h_y(self):
        hx, hy = flow_entropy(self.sheared_flow(3.0, direction=(1.0, 0.0)))
        assert hx > hy
        hx, hy = flow_entropy(self.sheared_flow(3.0, direction=(0.0, 1.0)))
        assert hy > hx

    def test_a_rigid_translation_is_no_shear(self):
        np.testing.assert_array_equal(flow_entropy(np.full((50, 2), 3.0)), [0.0, 0.0])

    def test_batched_flow(self):
        flows = np.stack([self.sheared_flow(1.0), self.sheared_flow(4.0)])
        h = flow_entropy(flows)
        assert h.shape == (2, 2)
        np.testing.assert_allclose(h[1], flow_entropy(flows[1]))

    def test_bad_flow_is_named(self):
        with pytest.raises(ValueError, match=r"\[\.\.\., N, 2\]"):
            flow_entropy(np.zeros((10, 3)))
        with pytest.raises(ValueError, match="NaN"):
            flow_entropy(np.full((10, 2), np.nan))
        with pytest.raises(ValueError, match="bin_width"):
            flow_entropy(np.zeros((10, 2)), bin_width=0.0)


class TestFlowShear:
    sheared_flow = staticmethod(TestFlowEntropy.sheared_flow)

    def test_a_shear_and_its_reverse_have_one_entropy_and_opposite_shear(self):
        ahead, behind = self.sheared_flow(3.0, (0.0, 1.0)), self.sheared_flow(-3.0, (0.0, 1.0))
        np.testing.assert_array_equal(flow_entropy(ahead), flow_entropy(behind))
        assert flow_shear(ahead)[1] > 0.5 and flow_shear(behind)[1] == -flow_shear(ahead)[1]
        assert flow_shear(ahead)[0] == 0.0

    def test_shear_is_the_mean_displacement_and_grows_linearly(self):
        flow = self.sheared_flow(2.0, (1.0, 0.0))
        np.testing.assert_allclose(flow_shear(flow), flow.mean(0), rtol=1e-6)
        np.testing.assert_allclose(flow_shear(2 * flow), 2 * flow_shear(flow), rtol=1e-6)
        np.testing.assert_allclose(flow_shear(np.full((50, 2), 3.0)), [3.0, 3.0])

    def test_batched_empty_and_bad_flow(self):
        flows = np.stack([self.sheared_flow(1.0), self.sheared_flow(4.0)])
        np.testing.assert_allclose(flow_shear(flows)[1], flow_shear(flows[1]))
        np.testing.assert_array_equal(flow_shear(np.zeros((3, 0, 2))), np.zeros((3, 2)))
        with pytest.raises(ValueError, match=r"\[\.\.\., N, 2\]"):
            flow_shear(np.zeros((10, 3)))
        with pytest.raises(ValueError, match="NaN"):
            flow_shear(np.full((10, 2), np.inf))


class TestExtractorOnImages:
    def test_flow_entropy_from_images_grows_with_shear_and_resets(self):
        size = (120, 160)
        centres = marker_grid(*size, 12.0)
        reference = render_markers(*size, centres)
        extractor = TactileFeatureExtractor(features=("h_x", "h_y"))
        extractor.reset(reference)
        h_x = []
        # Shear builds up frame by frame, as a push does: the tracker follows it incrementally.
        for amplitude in np.linspace(0.5, 6.0, 12):
            moved = centres + shear_field(centres, (amplitude, 0.0), (80, 60), 30.0)
            h = extractor(rgb=render_markers(*size, moved))
            h_x.append(h[0])
            assert h[0] > h[1]
        assert h_x[-1] > h_x[0] > 0
        extractor.reset(reference)
        np.testing.assert_array_equal(extractor(rgb=reference), [0.0, 0.0])

    def test_the_shear_features_follow_the_marker_images_with_their_sign(self):
        size = (120, 160)
        centres = marker_grid(*size, 12.0)
        reference = render_markers(*size, centres)
        extractor = TactileFeatureExtractor(features=ALL_FEATURES)
        for sign in (1.0, -1.0):
            extractor.reset(reference)
            for amplitude in np.linspace(0.5, 4.0, 8):
                field = shear_field(centres, (0.0, sign * amplitude), (80, 60), 30.0)
                values = extractor(
                    depth=np.zeros(size, np.float32), rgb=render_markers(*size, centres + field)
                )
            # Lucas-Kanade recovers the mean displacement within a tenth of a pixel
            np.testing.assert_allclose(values[5:], field.mean(0), atol=0.1)
            assert sign * values[6] > 0.5

    def test_missing_images_and_unknown_features_are_named(self):
        with pytest.raises(ValueError, match="subset"):
            TactileFeatureExtractor(features=("mu_z",))
        with pytest.raises(ValueError, match="depth image"):
            TactileFeatureExtractor(features=("sigma",))(rgb=np.zeros((8, 8, 3), np.uint8))
        with pytest.raises(ValueError, match="RGB image"):
            TactileFeatureExtractor(features=("h_x",))(depth=np.zeros((8, 8), np.float32))


class TestDepthFromRgb:
    def test_identical_frames_give_zero_depth(self):
        rgb = np.repeat(render_markers(60, 80, marker_grid(60, 80, 10.0))[..., None], 3, -1)
        assert depth_from_rgb(rgb, rgb).max() == 0.0

    def test_a_coloured_press_is_found_where_it_is_and_markers_do_not_count(self):
        grey = render_markers(60, 80, marker_grid(60, 80, 10.0))
        reference = np.repeat(grey[..., None], 3, -1)
        pressed = reference.astype(np.int16)
        yy, xx = np.mgrid[0:60, 0:80]
        region = (xx - 55) ** 2 + (yy - 20) ** 2 < 8**2
        # The gel's colour shifts under contact.
        pressed[region] += np.array([40, -20, 30], np.int16)
        depth = depth_from_rgb(reference, np.clip(pressed, 0, 255).astype(np.uint8))
        mu_x, mu_y, sigma = depth_moments(depth)
        assert sigma > 0
        assert mu_x == pytest.approx(55.5 / 80, abs=0.03)
        assert mu_y == pytest.approx(20.5 / 60, abs=0.03)
        # Smoothing spreads the press by a few pixels, no further.
        far = (xx - 55) ** 2 + (yy - 20) ** 2 > 14**2
        assert depth[far].max() == 0.0

    def test_a_uniform_exposure_change_is_not_contact(self):
        rgb = np.full((40, 40, 3), 120, np.uint8)
        assert depth_from_rgb(rgb, rgb + 15).max() == 0.0

    def test_bad_images_are_named(self):
        with pytest.raises(ValueError, match="RGB image"):
            depth_from_rgb(np.zeros((8, 8)), np.zeros((8, 8)))
        with pytest.raises(ValueError, match="sizes differ"):
            depth_from_rgb(np.zeros((8, 8, 3)), np.zeros((9, 8, 3)))
