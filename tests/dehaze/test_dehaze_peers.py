import numpy as np

from pmastro.dehaze import dark_channel_prior, dark_object_subtraction


def test_dark_object_subtraction_offsets_to_one_percent():
    rng = np.random.default_rng(0)
    a = rng.uniform(0.05, 0.3, size=(2, 50, 50))
    a[0, 0, 0] = np.nan
    out = dark_object_subtraction(a)
    for i in range(2):
        v = a[i][np.isfinite(a[i])]
        ok = np.isfinite(a[i])
        np.testing.assert_allclose(out[i][ok] - a[i][ok], 0.01 - np.percentile(v, 0.1),
                                   atol=1e-15)
    assert np.isnan(out[0, 0, 0])


def test_dark_channel_prior_removes_uniform_haze():
    rng = np.random.default_rng(1)
    j = rng.uniform(0.0, 0.4, size=(3, 64, 64))
    j[:, ::8, ::8] = 0.0  # dark pixels in every patch: the prior holds
    air = np.array([0.8, 0.85, 0.9])
    j[:, :16, :16] = air[:, None, None]  # an opaque (sky-like) region gives the airlight
    t = 0.6
    hazy = j * t + air[:, None, None] * (1 - t)
    hazy[:, 5, 5] = np.nan
    out = dark_channel_prior(hazy)
    ok = np.isfinite(out[0])
    assert np.isnan(out[:, 5, 5]).all()
    assert np.sqrt(np.mean((out[:, ok] - j[:, ok]) ** 2)) < 0.3 * np.sqrt(
        np.mean((hazy[:, ok] - j[:, ok]) ** 2))
