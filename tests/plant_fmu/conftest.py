"""Make the closed-form oracle ``plant_oracle`` importable in any pytest import mode.

``tests/plant_fmu`` deliberately has no ``__init__.py``: as a package it would be named
``plant_fmu`` and shadow the real ``plant_fmu`` package.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
