import numpy as np
import pytest

from nite import DOBLoop, paper
from nite.errors import AssumptionError
from nite.mimo import averaged_steady_state
from nite.simulation import simulate
from nite.theory import theorem1


@pytest.mark.parametrize("make, args, noise", [
    (paper.eq3, (1.0, 0.4, 0.04), "gaussian"),
    (paper.eq3, (1.0, 0.4, 0.04), "uniform"),
    (paper.eq17, (1.0, 1.5, 0.1), "gaussian"),
    (paper.eq3_pi, (1.0, 0.4, 0.04), "gaussian"),
    (lambda: DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1),
     (1.0, 0.4, 0.04), "gaussian"),
])
def test_general_steady_state_reproduces_theorem1(make, args, noise):
    loop = make()
    ss = averaged_steady_state(loop, *args, noise=noise)
    assert ss.error[0] == pytest.approx(float(theorem1(loop, *args, noise=noise).e_ss), abs=1e-10)


def test_mimo_prediction_matches_simulation():
    """Fig. 22: predicted per-channel errors against 64 runs at dt = 2.5e-4 (4 standard
    errors plus the O(dt) averaging allowance 4 dt)."""
    R = paper.mimo_eq18_23()
    pred = averaged_steady_state(R, [1, 1], [0.4, 0.6], [0.04, 0.04])
    np.testing.assert_allclose(pred.kappa, [4.08, 4.16], rtol=1e-12)
    res = simulate(R, 60, 2.5e-4, r=[1, 1], d=[0.4, 0.6], d_time=20, sigma=[0.04, 0.04],
                   runs=64, seed=9, window=(40, 60), keep=0)
    assert np.all(np.abs(res.mean_error - pred.error) < 4 * res.stderr + 4 * 2.5e-4)
    assert np.all(pred.error < -0.3)


def test_mimo_pi_predicts_zero():
    pred = averaged_steady_state(paper.mimo_eq18_23(pi=True), [1, 1], [0.4, 0.6], [0.04, 0.04])
    np.testing.assert_allclose(pred.error, 0.0, atol=1e-9)


def test_assumption2_per_channel():
    with pytest.raises(AssumptionError, match="channel 2"):
        averaged_steady_state(paper.mimo_eq18_23(), [1, 1], [0.4, 1.6], [0.04, 0.04])
