"""The PyTorch port of the reference planner computes what the reference computed: every output of
the golden fixtures (produced by the reference's own code) within the fixtures' tolerances. This
is what makes weaver-bench's "ours vs the reference" a comparison with the reference."""

import os
import pathlib
import sys

import pytest

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import weaver_ref  # noqa: E402

FIXTURES = pathlib.Path(os.environ.get("WEAVER_FIXTURES", HERE.parents[3] / "shared" / "fixtures"))
NAMES = ["weaver-tiny-steer", "weaver-tiny-pyramid"]


@pytest.mark.parametrize("name", NAMES)
def test_the_port_matches_the_reference_fixture(name):
    err = weaver_ref.check(str(FIXTURES / name))
    # The fixtures README's tolerances for a faithful f32 port.
    assert err["forward"] <= 1e-4, err
    for key in ("rollout", "rollout_uncached", "rewards", "values", "advantages"):
        assert err[key] <= 2e-4, (key, err)
    assert err["best"] == err["expected_best"], err


def test_the_fixture_tells_the_32_wide_rope_grid_from_the_natural_one(monkeypatch):
    """The check above can fail: with the patch grid's own width (10) instead of the reference's
    32-wide table the single forward pass is far outside the tolerance."""
    real = weaver_ref.Config.__init__

    def natural_grid(self, raw, task_dim):
        real(self, raw, task_dim)
        self.rope_grid = 10

    monkeypatch.setattr(weaver_ref.Config, "__init__", natural_grid)
    err = weaver_ref.check(str(FIXTURES / "weaver-tiny-steer"))
    assert err["forward"] > 1e-3, err
