"""The benchmarks: scripts run as ``python benchmarks/<name>.py``, which import their shared
helpers (:mod:`timing`, :mod:`recording`, :mod:`device_profile`) as siblings. This file makes the
folder a package too, so the tests can import those helpers as ``benchmarks.<name>``."""
