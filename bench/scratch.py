"""A bench's scratch folder, removed when the bench exits.

Exported ONNX files and checkpoints are hundreds of MB per run; folders left in /tmp by earlier benches
once filled the disk that CI shares. `atexit` also runs after Ctrl-C (KeyboardInterrupt unwinds normally).
The bench scripts import it as `from scratch import scratch_folder` (bench/ is first on sys.path).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path


def scratch_folder(prefix: str) -> Path:
    """A new temporary folder that is deleted, with everything in it, when the process exits."""
    folder = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder
