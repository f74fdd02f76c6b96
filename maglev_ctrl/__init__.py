"""maglev_ctrl: levitation control and vehicle-guideway interaction of EMS maglev trains.

Layout (parameters -> vehicle model -> guideway -> coupling -> simulation -> analysis):

- :mod:`maglev_ctrl.params`   strict parameter files under ``models/``
- :mod:`maglev_ctrl.vehicle`  symbolic UTM vehicle (CasADi), 3D and 2D
- :mod:`maglev_ctrl.linear`   python-control export, poles and modes, margins
- :mod:`maglev_ctrl.cli`      the ``maglev-ctrl`` command

Conventions: x along the track, y lateral, z positive downward; a gap grows when the
magnet moves away from the rail.  SI units throughout.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("maglev_ctrl")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from .params import ParameterError, Params, default_params, load_params  # noqa: E402

__all__ = ["__version__", "ParameterError", "Params", "default_params", "load_params"]
