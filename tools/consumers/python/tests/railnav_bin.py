"""The railnav binary the consumer tests run: RAILNAV_BIN (tools/test.sh
sets it), else the repository's debug or release build, else PATH."""

import os
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[4]


def railnav_bin():
    env = os.environ.get("RAILNAV_BIN")
    if env:
        return env
    for p in [ROOT / "target" / "debug" / "railnav", ROOT / "target" / "release" / "railnav"]:
        if p.exists():
            return str(p)
    return shutil.which("railnav")
