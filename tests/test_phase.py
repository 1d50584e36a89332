import numpy as np
import pytest

from skyfire.render.phase import LOBES, Lobe, Phase

from .tolerances import PHASE_INTEGRAL_ATOL

PHASES = [Phase((Lobe(t, g),)) for t in LOBES for g in ((0.0, 0.5, -0.7, 0.9) if LOBES[t][2] else (0.0,))]
PHASES.append(Phase.from_spec({"type": "mix", "lobes": [{"type": "hg", "g": 0.8, "weight": 3},
                                                       {"type": "hg", "g": -0.3, "weight": 1},
                                                       {"type": "rayleigh", "weight": 1}]}))


def integrate(phase, n=200_000):
    # midpoint rule over mu in [-1, 1]; azimuth integrates to 2 pi
    mu = -1 + (np.arange(n) + 0.5) * (2.0 / n)
    return 2 * np.pi * phase(mu).sum() * (2.0 / n)


@pytest.mark.parametrize("phase", PHASES, ids=lambda p: "+".join(f"{l.type}{l.g}" for l in p.lobes))
def test_phase_integrates_to_one(phase):
    assert abs(integrate(phase) - 1.0) < PHASE_INTEGRAL_ATOL


def test_rayleigh_is_symmetric():
    p = Phase.from_spec("rayleigh")
    mu = np.linspace(-1, 1, 101)
    np.testing.assert_allclose(p(mu), p(-mu), rtol=1e-12)


@pytest.mark.parametrize("g", [-0.5, 0.3, 0.85])
def test_hg_mean_cosine_is_g(g):
    p = Phase.from_spec({"type": "hg", "g": g})
    n = 200_000
    mu = -1 + (np.arange(n) + 0.5) * (2.0 / n)
    assert abs(2 * np.pi * (mu * p(mu)).sum() * (2.0 / n) - g) < 1e-4


def test_forward_is_toward_the_light():
    # g > 0: strongest when the direction light travels points at the eye (mu = 1)
    p = Phase.from_spec({"type": "hg", "g": 0.6})
    assert p(1.0) > p(0.0) > p(-1.0)


def test_bad_phase_specs_name_the_problem():
    with pytest.raises(ValueError, match="unknown phase type"):
        Phase.from_spec({"type": "mie"})
    with pytest.raises(ValueError, match="takes no 'g'"):
        Phase.from_spec({"type": "rayleigh", "g": 0.3})
    with pytest.raises(ValueError, match="g must be"):
        Phase.from_spec({"type": "hg", "g": 1.5})
    with pytest.raises(ValueError, match="unknown phase key"):
        Phase.from_spec({"type": "hg", "gg": 0.3})


@pytest.mark.parametrize("phase", PHASES, ids=lambda p: "+".join(f"{l.type}{l.g}" for l in p.lobes))
def test_coefficients_are_the_phase(phase):
    # the form the kernels evaluate the octaves' phases in (kernels/shade.h, octave_phase):
    # every lobe A (1 + C mu^2) / (E + F mu)^1.5, the unused ones 0
    mu = np.linspace(-1, 1, 41)
    A, C, E, F = phase.coefficients().T[:, :, None]
    np.testing.assert_allclose((A * (1 + C * mu * mu) / (E + F * mu) ** 1.5).sum(0), phase(mu), rtol=1e-12)
