"""How every command hands over its result: JSON to a file or to stdout (`-`), and the
text table on stdout unless the JSON went there."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["emit"]


def emit(result: Any, target: str | None, text: str | None) -> None:
    """Write `result` as JSON to `target` (a path, or `-` for stdout); print `text` (if
    any) unless the JSON took stdout."""
    if target == "-":
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return
    if target:
        Path(target).write_text(json.dumps(result, indent=2))
    if text is not None:
        print(text)
