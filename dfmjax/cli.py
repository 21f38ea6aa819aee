"""Helpers shared by the absl command-line scripts: one clear line on bad input, no traceback."""

from __future__ import annotations

import importlib.util
import os
import sys
from typing import Callable

from dfmjax.errors import DfmError

__all__ = ["run", "start", "load_config_file", "fail"]


def fail(message: str, code: int = 2) -> None:
    """Print ``error: message`` on stderr and exit with ``code``."""
    sys.stderr.write(f"error: {message}\n")
    sys.stderr.flush()
    os._exit(code) if code == 3 else sys.exit(code)


def run(main: Callable) -> None:
    """``absl.app.run(main)``, turning :class:`DfmError` (and a missing file) into one line."""
    from absl import app, logging

    def wrapped(argv):
        logging.set_verbosity(logging.WARNING)  # keep orbax's INFO chatter out of the console
        try:
            return main(argv)
        except DfmError as e:
            fail(str(e))
        except FileNotFoundError as e:
            fail(f"{e.filename}: no such file")
        except KeyboardInterrupt:
            fail("interrupted", 130)

    app.run(wrapped)


def start(argv, cache_dir: str = None) -> None:
    """Common start of every script: refuse stray positional arguments, set the cache dir."""
    if len(argv) > 1:
        raise DfmError(f"unexpected arguments: {' '.join(argv[1:])}")
    if cache_dir:
        from dfmjax import cache

        cache.set_cache_dir(cache_dir)


def load_config_file(path: str):
    """Load ``get_config()`` from a Python config file (Flax-examples style)."""
    if not os.path.isfile(path):
        raise DfmError(f"--config {path}: no such config file")
    spec = importlib.util.spec_from_file_location("dfmjax_user_config", path)
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except Exception as e:
        raise DfmError(f"--config {path}: cannot be loaded ({type(e).__name__}: {e})") from None
    if not hasattr(mod, "get_config"):
        raise DfmError(f"--config {path}: defines no get_config()")
    return mod.get_config()
