"""make_driver called directly (not through a recipe) with no path for a kind that needs one."""

from __future__ import annotations

import pytest

from vopdata.collectors.sim.drivers import make_driver
from vopdata.errors import ConfigError


@pytest.mark.parametrize("kind", ["torchscript", "callable", "policy"])
def test_a_driver_that_needs_a_path_refuses_none_in_one_line(kind):
    # The recipe reader refuses this first; a direct call gave `callable` an AttributeError
    # from None.partition and the other two "driver: None: not a loadable TorchScript file".
    with pytest.raises(
        ConfigError, match=rf"^driver\.path: a {kind} driver needs a path, got None$"
    ):
        make_driver(kind, None, {"predictor": "p.pt"}, envs=1, dt=0.1, radius=0.3)
