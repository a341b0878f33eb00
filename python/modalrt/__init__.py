"""modalrt from Python.

- ``modalrt.read_log(path)`` — a log directory or ``.mrtlog`` file as numpy arrays by column
  name, with gaps, events and parameter sets (CRC checked);
- ``modalrt.read_frd(path)`` / ``modalrt.to_control(frd)`` — an FRD CSV as arrays, and as a
  python-control ``FrequencyResponseData``;
- ``modalrt.replay(log, params=None)`` — the loop's own kernel over a recorded run (the Rust
  code): an audit of every logged command bit for bit, or what another set would have sent;
- ``modalrt.live.subscribe(rig)`` — blocks of live samples of a running rig over iceoryx2
  (``import modalrt.live``; needs the ``iceoryx2`` package of the Rust crate's version).

The ctypes payloads (``modalrt.payload``) are checked against the Rust build's layout file
when this package is imported.
"""

from . import payload
from .frd import Frd, FrdError, read_frd, to_control
from .log import Log, LogError, read_log
from .replay import Replay, ReplayError, replay

__version__ = "0.1.0"
__all__ = ["Frd", "FrdError", "Log", "LogError", "Replay", "ReplayError", "payload", "read_frd",
           "read_log", "replay", "to_control"]
