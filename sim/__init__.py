"""The MuJoCo simulator: a pure world core (:mod:`sim.world`) and its Zenoh node (:mod:`sim.node`).

Offscreen rendering defaults to OSMesa (``MUJOCO_GL=osmesa``, Debian ``libosmesa6``) when
nothing else is set; the variable must be set before mujoco is first imported.
"""

import os
import sys

if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "osmesa")
