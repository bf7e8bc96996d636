"""python-control's discrete-time nlsys on the ZOH loop agrees with nite's kernel."""

import numpy as np
import pytest

from nite import paper
from nite._python_control_ref import python_control_discrete_loop, python_control_discrete_response
from nite.simulation import noise_samples, simulate


@pytest.mark.parametrize("make, d", [(paper.eq3, 0.4), (paper.eq17, 1.5)])
def test_discrete_python_control_loop_matches_the_kernel(make, d):
    """The same loop, the same noise samples: trajectories agree to 1e-12 (rounding only),
    and the disturbance drives the actuator into saturation, so the nonlinearity is tested."""
    loop = make()
    dt, n = 1e-3, 3000
    D = loop.realization().discretize(dt)
    noise = noise_samples(4, 0, n, sigma=0.04)
    res = simulate(loop, n * dt, dt, noise=noise, d=d, d_time=1.0, record_every=1)
    k = np.arange(n)
    y_pc = python_control_discrete_response(D, n, np.ones(n), np.where(k >= 1000, d, 0.0),
                                            noise)
    assert np.max(np.abs(y_pc[0] - res.y[0, 0])) < 1e-12
    assert np.max(np.abs(res.v[0, 0])) == pytest.approx(D.beta[0])  # it saturates


def test_discrete_loop_needs_a_discrete_realization():
    with pytest.raises(ValueError, match="discretized"):
        python_control_discrete_loop(paper.eq3().realization())
