"""The letter task: rasteriser against exact distances, rewards, via-point models, the teacher, errors."""

import math
import re

import numpy as np
import pytest
import torch

from vptorch.envs import LetterTask, Rasterizer, context_features, word_strokes


@pytest.fixture(scope="module")
def task():
    return LetterTask()


def distance_to_polyline(points, height, width):
    """Distance (H, W) from every pixel centre to a polyline, in NumPy: the reference."""
    pts = np.asarray(points, dtype=float)
    ys, xs = np.mgrid[0:height, 0:width].astype(float)
    centres = np.stack([xs, ys], -1)[..., None, :]  # (H, W, 1, 2)
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(((centres - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-300), 0, 1)
    nearest = a + t[..., None] * ab
    return np.sqrt(((centres - nearest) ** 2).sum(-1)).min(-1)


@pytest.mark.parametrize("points", [
    [(5.0, 10.0), (40.0, 10.0)],
    [(8.0, 3.0), (8.0, 30.0), (30.0, 30.0)],
    [(5.0, 5.0), (30.0, 30.0), (45.0, 15.0)],
])
@pytest.mark.parametrize("thickness", [1.0, 3.0, 5.0, 7.0])
def test_rasteriser_is_exact_on_paths_through_pixel_centres(points, thickness):
    """Axis-aligned and 45° strokes between pixel centres: the pen inks exactly the pixels
    whose centre lies within thickness / 2 of the stroke (no slack: one pixel off fails)."""
    H, W = 36, 50
    ours = Rasterizer(H, W, thickness)(torch.tensor(points)).numpy()
    reference = distance_to_polyline(points, H, W) <= thickness / 2 + 1e-9
    assert np.array_equal(ours, reference)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("thickness", [3.0, 4.5])
def test_rasteriser_inks_within_half_a_pixel_diagonal_of_the_exact_stroke(seed, thickness):
    """Arbitrary strokes: every pixel whose centre is within r − √2/2 of the path is inked,
    none beyond r + √2/2 (the path's pixel is its rounded position, at most √2/2 away)."""
    H, W = 40, 60
    rng = np.random.default_rng(seed)
    points = np.cumsum(rng.normal(size=(8, 2)) * 6, 0) + [30.0, 20.0]
    ours = Rasterizer(H, W, thickness)(torch.tensor(points)).numpy()
    distance = distance_to_polyline(points, H, W)
    slack = math.sqrt(2) / 2 + 1e-9
    assert ours[distance <= thickness / 2 - slack].all()
    assert not ours[distance > thickness / 2 + slack].any()
    assert ours.sum() > 0


def test_rasteriser_is_batched_and_clips():
    r = Rasterizer(20, 30, 3.0)
    paths = torch.tensor([[[2.0, 2.0], [25.0, 15.0]], [[-50.0, 5.0], [100.0, 5.0]]])
    images = r(paths)
    assert images.shape == (2, 20, 30)
    for i in range(2):
        assert torch.equal(images[i], r(paths[i]))
    assert images[1, 4:7].all() and not images[1, :3].any()  # a row across, clipped
    assert not r(torch.tensor([[500.0, 500.0], [600.0, 600.0]])).any()
    with pytest.raises(ValueError, match="finite"):
        r(torch.tensor([[0.0, float("nan")], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        r(torch.zeros(4, 3))



def test_rasteriser_names_bad_sizes_and_a_pen_wider_than_needed():
    """``int()`` made a 2.7-pixel image 2 pixels and passed -5 on to torch; a pen of 1e9
    pixels hung the process building its disc. The widest pen allowed inks the whole image
    from one pixel in a corner, as any wider one would."""
    for height in (2.7, -5, 0, "a", True):
        with pytest.raises(ValueError, match=f"height must be an integer >= 1, got {height!r}"):
            Rasterizer(height, 30, 1.0)
    with pytest.raises(ValueError, match="width must be an integer >= 1, got 0"):
        Rasterizer(20, 0, 1.0)
    for thickness in (1e9, 100.5):
        with pytest.raises(ValueError, match=r"thickness must be at most 2 \(height \+ width\) "
                                             r"= 100 pixels \(a wider pen inks the whole "
                                             rf"image\), got {re.escape(f'{thickness:g}')}"):
            Rasterizer(20, 30, thickness)
    widest = Rasterizer(20, 30, 100.0)
    assert widest(torch.tensor([[0.0, 0.0]])).all()
    assert not Rasterizer(20, 30, 2.0)(torch.tensor([[0.0, 0.0]]))[10:].any()  # a narrow one

@pytest.mark.parametrize("thickness", [1.0, 2.0, 3.0, 4.5, 7.3])
def test_rasteriser_dilates_by_exactly_the_disc(thickness):
    """The row-wise dilation equals OR-ing the hit pixels shifted by every offset of the disc."""
    r = Rasterizer(40, 60, thickness)
    span = int(thickness / 2)
    g = torch.Generator().manual_seed(0)
    inner = torch.tensor([60.0 - 2 * span - 2, 40.0 - 2 * span - 2])
    paths = torch.rand(20, 50, 2, generator=g, dtype=torch.float64) * inner + span + 1
    hits = Rasterizer(40, 60, 1.0)(paths)  # a pen of one pixel: the pixels the paths touch
    padded = torch.nn.functional.pad(hits, (span, span, span, span))
    expected = torch.zeros_like(hits)
    for dy in range(-span, span + 1):
        for dx in range(-span, span + 1):
            if dy * dy + dx * dx <= thickness**2 / 4 + 1e-9:
                expected |= padded[:, span + dy : span + dy + 40, span + dx : span + dx + 60]
    assert torch.equal(r(paths), expected)


def test_resampled_points_are_at_most_half_a_pixel_apart():
    g = torch.Generator().manual_seed(1)
    paths = torch.cumsum(torch.randn(5, 40, 2, generator=g, dtype=torch.float64) * 3, 1)
    points, owner = Rasterizer._resample(paths, 64)
    assert torch.equal(owner[:-5].unique_consecutive(), torch.arange(5))
    for i in range(5):
        along = points[:-5][owner[:-5] == i]
        along = torch.cat([along, paths[i, -1:]])  # the end point closes each path
        assert float((along[1:] - along[:-1]).norm(dim=-1).max()) <= 0.5 + 1e-12
        torch.testing.assert_close(along[0], paths[i, 0], rtol=0, atol=0)


def test_target_is_the_word_with_thickness(task):
    assert task.target.shape == (task.height, task.width)
    strokes = word_strokes("robot", "cursive")
    assert len(strokes) == 7
    # Pixels ≈ length × thickness: the strokes' length in pixels times 3 px, within 25 %.
    length = sum(float((task.to_pixels(s)[1:] - task.to_pixels(s)[:-1]).norm(dim=-1).sum())
                 for s in strokes)
    assert abs(int(task.target.sum()) - 3 * length) < 0.25 * 3 * length


def test_rewards_on_hand_made_counts(task):
    on, off = torch.tensor([0, 9, 100]), torch.tensor([5, 4, 200])
    torch.testing.assert_close(task.rewards_from_overlap(on, off),
                               torch.tensor([-1e4, -1e3, -1e4 / 101]))
    ink = LetterTask(reward="ink")
    torch.testing.assert_close(ink.rewards_from_overlap(on, off),
                               torch.tensor([-1e4, -1e4 / 6, -1e4]))


def test_scribbling_games_the_paper_reward_but_not_the_ink_reward(task):
    # A pen sweeping the whole canvas row by row.
    rows = torch.arange(0, task.height, 2.0)
    sweep = torch.stack([torch.tensor([[0.0, y], [task.width - 1.0, y]]) for y in rows]).reshape(-1, 2)
    ink = task.rasterizer(sweep)
    on = (ink & task.target).sum()
    off = ink.sum() - on
    assert on == task.target.sum()  # every target pixel is covered
    paper, honest = LetterTask(reward="paper"), LetterTask(reward="ink")
    word = task.rasterizer(task.clean_path(task.times))
    w_on = (word & task.target).sum()
    w_off = word.sum() - w_on
    assert paper.rewards_from_overlap(on, off) > paper.rewards_from_overlap(w_on, w_off)
    assert honest.rewards_from_overlap(on, off) < honest.rewards_from_overlap(w_on, w_off)


def test_via_point_models_are_exact_for_transformed_targets(task):
    generator = torch.Generator().manual_seed(0)
    contexts = task.sample_contexts(5, generator)
    models = task.via_point_models(12)
    clean = task.clean_path(torch.tensor([v.time for v in models]))
    for phi in contexts:
        predicted = torch.stack([v.position @ phi for v in models])
        torch.testing.assert_close(predicted, task.transform(clean, phi), rtol=0, atol=1e-12)
    # The transform is a rotation-and-scale about the start: check one by hand.
    phi = context_features(math.pi / 2, 2.0, 1.0)
    p = task.y0 + torch.tensor([1.0, 0.0])
    torch.testing.assert_close(task.transform(p[None], phi)[0], task.y0 + torch.tensor([0.0, 2.0]))


def test_least_squares_via_point_models_recover_the_exact_ones(task):
    fitted = task.fit_via_point_models(12, generator=torch.Generator().manual_seed(2))
    exact = task.via_point_models(12)
    for f, e in zip(fitted, exact, strict=True):
        assert f.time == e.time
        torch.testing.assert_close(f.position, e.position, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="demonstrations"):
        task.fit_via_point_models(5, demonstrations=3)


def test_contexts_lie_in_the_papers_ranges(task):
    phi = task.sample_contexts(1000, torch.Generator().manual_seed(1))
    rotation = torch.atan2(phi[:, 2], phi[:, 0])
    sx, sy = phi[:, [0, 2]].norm(dim=1), phi[:, [1, 3]].norm(dim=1)
    assert rotation.abs().max() <= math.pi / 4 + 1e-12
    assert sx.min() >= 0.6 - 1e-12 and sx.max() <= 1.4 + 1e-12 and sy.min() >= 0.6 - 1e-12
    # ... and fill them: 1000 uniform draws come within 1 % of each end of every range.
    for value, lo, hi in ((rotation, -math.pi / 4, math.pi / 4), (sx, 0.6, 1.4), (sy, 0.6, 1.4)):
        assert value.min() < lo + 0.01 * (hi - lo) and value.max() > hi - 0.01 * (hi - lo)
    assert abs(float(torch.corrcoef(torch.stack([sx, sy]))[0, 1])) < 0.1  # drawn apart
    assert torch.all(phi[:, 4] == 1)


def test_contextual_canvas_holds_every_context():
    task = LetterTask(contextual=True)
    for degrees in (-45, 45):
        for sx, sy in ((1.4, 1.4), (0.6, 1.4), (1.4, 0.6)):
            phi = context_features(math.radians(degrees), sx, sy)
            path = task.transform(task.path, phi)
            assert path[:, 0].min() >= 0 and path[:, 0].max() <= task.width - 1
            assert path[:, 1].min() >= 0 and path[:, 1].max() <= task.height - 1


def test_demonstration_is_seeded_and_fit_recovers_dmp_paths(task):
    t1, d1 = task.demonstration(seed=3)
    _, d2 = task.demonstration(seed=3)
    _, d3 = task.demonstration(seed=4)
    assert torch.equal(d1, d2) and not torch.equal(d1, d3)
    # Spatially the word with noise of std 1.5 px per axis (so ~1.9 px in 2-D) ...
    dense = task.clean_path(torch.linspace(0, 1, 5000))
    spatial = torch.cdist(d1, dense).min(dim=1).values
    assert 0.5 < spatial.mean() < 4.0
    # ... and at uneven speed: at equal times it is further from the clean path.
    assert (d1 - task.clean_path(t1)).norm(dim=-1).mean() > 2 * spatial.mean()
    theta = torch.randn(task.dmp.num_params, generator=torch.Generator().manual_seed(0)) * 100
    path = task.dmp.positions(theta, task.times, task.y0)
    fitted = task.fit_demonstration(task.times, path, ridge=0.0)  # a DMP path is recovered
    torch.testing.assert_close(task.dmp.positions(fitted, task.times, task.y0), path,
                               atol=1e-9, rtol=0)


def test_iou_is_intersection_over_union_of_the_pen_and_word_pixels(task):
    from vptorch import DMPPolicy

    prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5, y0=task.y0)
    theta = prior.condition(task.via_points(12, 1.0)).sample(
        (4,), generator=torch.Generator().manual_seed(0))
    ink, target = task.ink(theta), task.target
    expected = (ink & target).sum((-1, -2)) / (ink | target).sum((-1, -2))
    torch.testing.assert_close(task.iou(theta), expected.to(torch.float64), rtol=1e-15, atol=0)
    assert float(expected.min()) > 0.05 and float(expected.max()) < 0.95  # neither 0 nor 1


def test_the_clean_path_runs_at_constant_speed_along_the_word(task):
    """The teacher's path reaches the word's k-th vertex at the time its arc length says."""
    path = task.path.numpy()
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    pick = np.unique(np.linspace(0, len(path) - 1, 25).astype(int))
    pick = pick[np.r_[True, np.diff(arc[pick]) > 0]]  # vertices at distinct arc lengths
    times = torch.tensor(arc[pick] / arc[-1] * task.dmp.duration)
    np.testing.assert_allclose(task.clean_path(times).numpy(), path[pick], atol=1e-9)


def test_mean_of_via_point_policy_writes_the_word(task):
    from vptorch import DMPPolicy

    prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5, y0=task.y0)
    policy = prior.condition(task.via_points(30, 1.0))
    assert task.iou(policy.mean) > 0.6
    assert task.iou(prior.mean) < 0.2


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(word=""), ValueError, "word"),
    (dict(font="nosuchfont"), ValueError, "unknown font"),
    (dict(reward="pixels"), ValueError, "reward"),
    (dict(thickness=0.0), ValueError, "thickness"),
    (dict(num_steps=0), ValueError, "num_steps must be an integer >= 2"),  # at the 1st call
    (dict(num_steps=1), ValueError, "num_steps must be an integer >= 2"),  # a point's reward
])
def test_bad_configuration(kwargs, error, match):
    with pytest.raises(error, match=match):
        LetterTask(**kwargs)


def test_bad_parameters(task):
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):  # NumPy's
        task.demonstration(seed=-1)
    with pytest.raises(ValueError, match="theta"):
        task(torch.full((2, task.dmp.num_params), float("nan")))
    with pytest.raises(ValueError, match="theta"):
        task(torch.zeros(2, 5))
    # These were torch's own errors ("negative dimension -1", rand's argument types).
    for n in (-1, 2.5, "3"):
        with pytest.raises(ValueError, match=f"n must be an integer >= 0, got {n!r}"):
            task.sample_contexts(n, torch.Generator().manual_seed(0))
    with pytest.raises(TypeError, match="generator must be a torch.Generator or None, got int"):
        task.sample_contexts(2, 0)
    assert task.sample_contexts(0).shape == (0, 5)


def test_the_teachers_and_geometry_helpers_name_input_of_the_wrong_form(task):
    """Each gave a silent answer or a raw error: to_pixels took a (3,) point (two numbers
    back) and NaN; clean_path clamped times outside the movement to its ends; every=0 was
    "slice step cannot be zero"; point_model, fit_demonstration, transform and
    path_distances raised torch's size and index errors; ridge < 0 "math domain error";
    smoothness = 0 a NaN path."""
    cases = [
        (lambda: task.to_pixels([1.0, 2.0, 3.0]), r"points must have shape \(..., 2\)"),
        (lambda: task.to_pixels([float("nan"), 0.0]), "points must be finite"),
        (lambda: task.clean_path(torch.tensor([0.5, 1.5])),
         r"times must lie within the movement \[0, 1.0\], got up to 1.5"),
        (lambda: task.clean_path(torch.tensor([-0.1])), "times must be >= 0"),
        (lambda: task.via_points(5, every=0), "every must be an integer >= 1, got 0"),
        (lambda: task.via_points(5, offset=-1), "offset must be an integer >= 0, got -1"),
        (lambda: task.point_model(torch.zeros(3)), r"point must have shape \(2,\), got \(3,\)"),
        (lambda: task.point_model(torch.zeros(2), torch.ones(2, 5)),
         r"context must be one Φ of shape \(5,\)"),
        (lambda: task.fit_demonstration(task.times, torch.zeros(4, 2)),
         rf"path must have shape \({len(task.times)}, 2\), a point per time, got \(4, 2\)"),
        (lambda: task.fit_demonstration(*task.demonstration(), ridge=-1.0),
         "ridge must be finite and >= 0"),
        (lambda: task.demonstration(smoothness=0.0), "smoothness must be finite and > 0"),
        (lambda: task.demonstration(noise=-1.0), "noise must be finite and >= 0"),
        (lambda: task.transform(task.word_points, torch.ones(3)),
         r"context must have shape \(..., 5\), got \(3,\)"),
        (lambda: task.path_distances(torch.zeros(2, 5, 3)),
         r"pens must have shape \(N, T, 2\), got \(2, 5, 3\)"),
    ]
    for call, match in cases:
        with pytest.raises(ValueError, match=match):
            call()
    # Within their domain they answer as before: the path's ends, the word's own point.
    ends = task.clean_path(torch.tensor([0.0, 1.0], dtype=torch.float64))
    assert torch.equal(ends, task.path[[0, -1]])
    point = task.clean_path(torch.tensor([0.37]))[0]
    model = task.point_model(point)
    assert torch.allclose(model @ torch.tensor([1.0, 1, 0, 0, 1], dtype=torch.float64), point,
                          rtol=0, atol=1e-12)
    assert task.demonstration(noise=0.0)[1].isfinite().all()


def test_every_via_point_builder_rejects_a_bad_count(task):
    for build in (task.via_points, task.via_point_models, task.fit_via_point_models):
        with pytest.raises(ValueError, match="count"):
            build(0)
    torch.testing.assert_close(task.via_point_times(4), torch.tensor([0.25, 0.5, 0.75, 1.0]))


def test_a_word_with_characters_the_font_lacks_is_an_error():
    """``LetterTask("robot€")`` silently dropped the "€"."""
    for word in ("robot€", "€"):
        with pytest.raises(ValueError, match="no glyph for '€'"):
            LetterTask(word)


def brute_distances(pen, word):
    """Both mean nearest-point distances, written out in NumPy."""
    d = np.sqrt(((pen[:, None, :] - word[None, :, :]) ** 2).sum(-1))
    return d.min(1).mean(), d.min(0).mean()


def test_the_distance_reward_is_the_two_sided_mean_distance():
    task = LetterTask(reward="distance")
    rng = np.random.default_rng(0)
    pens = torch.tensor(rng.uniform(0, 80, size=(3, 50, 2)))
    to_word, to_pen = task.path_distances(pens)
    for i in range(3):
        ref = brute_distances(pens[i].numpy(), task.word_points.numpy())
        assert to_word[i].item() == pytest.approx(ref[0], rel=1e-12)
        assert to_pen[i].item() == pytest.approx(ref[1], rel=1e-12)
    # The word's points lie on its strokes, at most a pixel apart, and cover all of them.
    gaps = (task.word_points[1:] - task.word_points[:-1]).norm(dim=-1)
    assert (gaps <= 1.0 + 1e-9).sum() >= len(gaps) - len(task.strokes)


def test_the_distance_reward_equals_torch_cdists_minima_bit_for_bit():
    """The reward takes cdist's matrix-product formula to its minima before the root: every
    stored run's rewards stay as they were, for paths past and below cdist's 25-point
    switch, words moved by contexts, and with a gradient (where cdist itself runs)."""
    rng = np.random.default_rng(1)
    task = LetterTask(reward="distance", contextual=True)
    word = task.word_points
    for T in (3, 25, 26, 300):
        pens = torch.tensor(rng.uniform(0, 80, size=(20, T, 2)))
        context = task.sample_contexts(20, torch.Generator().manual_seed(T))
        for phi in (None, context):
            target = word.expand(20, *word.shape) if phi is None else task.transform(word, phi)
            d = torch.cdist(pens, target)
            to_word, to_pen = task.path_distances(pens, phi)
            assert torch.equal(to_word, d.min(-1).values.mean(-1)), (T, phi is None)
            assert torch.equal(to_pen, d.min(-2).values.mean(-1)), (T, phi is None)
    dash = LetterTask("-", reward="distance")  # both sides below 25 points: cdist's own path
    few = torch.tensor(rng.uniform(0, 30, size=(4, 12, 2)))
    d = torch.cdist(few, dash.word_points.expand(4, *dash.word_points.shape))
    assert dash.word_points.shape[0] < 25
    assert all(torch.equal(a, b) for a, b in zip(
        dash.path_distances(few), (d.min(-1).values.mean(-1), d.min(-2).values.mean(-1)),
        strict=True))
    with_grad = torch.tensor(rng.uniform(0, 80, size=(2, 300, 2)), requires_grad=True)
    to_word, to_pen = task.path_distances(with_grad)
    (to_word + to_pen).sum().backward()
    assert torch.isfinite(with_grad.grad).all() and with_grad.grad.abs().sum() > 0


def test_an_empty_batch_gets_empty_rewards_with_every_reward():
    """The distance reward raised torch.cat's "expected a non-empty list" for no samples;
    the overlap rewards and the insertion task return an empty tensor, as it now does."""
    for reward in ("paper", "ink", "distance"):
        for contextual in (False, True):
            task = LetterTask(reward=reward, contextual=contextual)
            theta = torch.zeros(0, task.dmp.num_params, dtype=torch.float64)
            context = torch.zeros(0, 5, dtype=torch.float64) if contextual else None
            rewards = task(theta, context)
            assert rewards.shape == (0,) and rewards.dtype == torch.float64, (reward, contextual)
    to_word, to_pen = LetterTask().path_distances(torch.zeros(0, 300, 2, dtype=torch.float64))
    assert to_word.shape == to_pen.shape == (0,)


def test_rewards_follow_thetas_dtype_with_every_reward():
    """float32 θ got float64 rewards (the other tasks follow θ's dtype). The float32 path's
    rewards are the float64 path's to float32's accuracy on a 300-step roll-out."""
    from vptorch import DMPPolicy

    for reward in ("paper", "ink", "distance"):
        task = LetterTask(reward=reward)
        prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5,
                                     y0=task.y0)
        theta = prior.condition(task.via_points(32, 1.0)).sample(
            (6,), generator=torch.Generator().manual_seed(1))
        exact, single = task(theta), task(theta.float())
        assert exact.dtype == torch.float64 and single.dtype == torch.float32, reward
        assert len(set(exact.tolist())) >= 4 and exact.min() > -1e4, reward  # none clamped
        # These six paths ink the same pixels in float32 (the counts' rewards differ by
        # float32's rounding, 5e-8); the distances move by 4e-5 relative.
        tolerance = 2e-4 if reward == "distance" else 1e-7
        torch.testing.assert_close(single.double(), exact, rtol=tolerance, atol=0)


def test_the_distance_reward_ranks_a_clean_tracing_above_every_scribble():
    task = LetterTask(reward="distance")
    times = task.times
    clean = task.clean_path(times)  # the word at constant speed
    T = len(times)
    u = torch.linspace(0, 1, T, dtype=torch.float64)
    lo, hi = task.word_points.min(0).values, task.word_points.max(0).values
    scribbles = {
        # back and forth over the word's whole box: covers (nearly) every target pixel
        "zigzag over the word": torch.stack([lo[0] + (hi[0] - lo[0]) * u,
                                             lo[1] + (hi[1] - lo[1]) * (0.5 + 0.5 * torch.sin(
                                                 60 * torch.pi * u))], -1),
        "the word with big loops": clean + 12 * torch.stack(
            [torch.cos(40 * torch.pi * u), torch.sin(40 * torch.pi * u)], -1),
        "the word then a stroke off it": torch.cat([task.clean_path(times[: T // 2] * 2),
                                                    torch.stack([u[: T - T // 2] * 80,
                                                                 torch.full((T - T // 2,), 2.0)],
                                                                -1)]),
        "half of the word": task.clean_path(times / 2),
    }
    paths = torch.stack([clean, *scribbles.values()])
    to_word, to_pen = task.path_distances(paths)
    rewards = -(to_word + to_pen)
    for i, name in enumerate(scribbles, start=1):
        assert rewards[0] > rewards[i], name
    # The zigzag covers the word nearly as well as the clean tracing (what the paper's
    # overlap reward pays for), yet the distance reward ranks it far below.
    ink = task.rasterizer(paths)
    on = (ink & task.target).sum((-1, -2))
    assert on[1] >= 0.9 * on[0]
    assert rewards[1] < 5 * rewards[0]


def test_the_distance_reward_gives_the_papers_prior_samples_distinct_rewards():
    from vptorch import DMPPolicy
    from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE

    task = LetterTask(reward="distance", contextual=True)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    g = torch.Generator().manual_seed(0)
    theta = prior.sample((150,), generator=g)
    contexts = task.sample_contexts(150, g)
    rewards = task(theta, contexts)
    assert torch.isfinite(rewards).all() and len(torch.unique(rewards)) == 150
    paper = LetterTask(reward="paper", contextual=True)(theta, contexts)
    assert len(torch.unique(paper)) < 150  # the overlap count ties (here: most are −10⁴)


def test_a_point_model_moves_the_point_with_the_word():
    """B of a point shown at one context predicts, at every other, where task.transform
    (the word's own rotation and scaling) puts that point."""
    task = LetterTask(contextual=True)
    g = torch.Generator().manual_seed(5)
    word_point = task.clean_path(torch.tensor([0.37]))  # (1, 2), in the word's frame
    shown_at, elsewhere = task.sample_contexts(1, g), task.sample_contexts(6, g)
    shown = task.transform(word_point, shown_at)[0, 0]
    B = task.point_model(shown, shown_at[0])
    expected = task.transform(word_point, elsewhere)[:, 0]
    torch.testing.assert_close(elsewhere @ B.T, expected, rtol=1e-12, atol=1e-10)
    torch.testing.assert_close(task.point_model(word_point[0]), B, rtol=1e-12, atol=1e-10)


def test_the_demonstration_fit_is_the_same_in_every_process():
    """MKL's default least squares (gelsy) rounds differently from one process to the next;
    the fit uses gelsd, so a seed gives the same start everywhere (hash seeds vary the
    processes' memory layout)."""
    import subprocess
    import sys

    code = ("import torch; torch.set_num_threads(1); from vptorch.envs import LetterTask; "
            "t = LetterTask(); times, demo = t.demonstration(seed=0); "
            "print(t.fit_demonstration(times, demo).numpy().tobytes().hex())")
    outputs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env={**__import__("os").environ, "PYTHONHASHSEED": str(seed)},
                              check=True).stdout for seed in (1, 2, 3)}
    assert len(outputs) == 1


def test_contexts_of_the_wrong_form_are_named():
    """A (3, 4) context was used without its constant, a (2, 5) one for 3 θ gave a raw
    broadcasting error, a NaN context NaN rewards: each is now named."""
    for reward in ("distance", "paper"):
        task = LetterTask(contextual=True, reward=reward, num_steps=60)
        theta = torch.zeros(3, task.dmp.num_params, dtype=torch.float64)
        one = context_features(0.2, 1.1, 0.9)
        assert task(theta, one).shape == (3,)  # one context for every θ
        torch.testing.assert_close(task(theta, one.expand(3, 5)), task(theta, one))
        for bad, match in ((torch.ones(3, 4), r"shape \(5,\) or \(3, 5\).*got \(3, 4\)"),
                           (torch.ones(2, 5), r"got \(2, 5\)"),
                           (torch.full((3, 5), float("nan")), "context must be finite"),
                           (2 * torch.ones(3, 5), "last feature must be the constant 1")):
            for call in (task, task.iou, task.distances):
                with pytest.raises(ValueError, match=match):
                    call(theta, bad.double())
