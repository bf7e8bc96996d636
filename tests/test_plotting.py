"""nite.plotting: the series tags the figure-data checks read, and the figure style."""

import matplotlib
import pytest
from matplotlib.figure import Figure
from matplotlib.mathtext import MathTextParser

from nite import plotting


def test_tag_refuses_an_unknown_kind():
    fig = Figure()
    (line,) = fig.subplots().plot([0, 1], [0, 1])
    assert plotting.tag(line, "ensemble", stderr=[0.1, 0.2])._nite_series["kind"] == "ensemble"
    with pytest.raises(ValueError, match="series kind 'spline'"):
        plotting.tag(line, "spline")


def test_style_sets_rcparams_and_leaves_matplotlib_unpatched():
    parse = MathTextParser.__dict__["_parse_cached"]
    with matplotlib.rc_context():
        plotting.style()
        assert matplotlib.rcParams["savefig.dpi"] == 110
        assert matplotlib.rcParams["svg.fonttype"] == "none"
        assert not matplotlib.rcParams["axes.spines.top"]
    assert MathTextParser.__dict__["_parse_cached"] is parse
