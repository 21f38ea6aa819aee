"""Shared bits of the benchmark scripts: run metadata and writing a result JSON."""

import datetime
import json
import os
import platform
import sys


def run_info() -> dict:
    """Command line, time, versions, machine and load average of this run."""
    import jax

    return dict(
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        timestamp=datetime.datetime.now().isoformat(timespec="seconds"),
        jax_version=jax.__version__,
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(), backend=jax.default_backend()),
        load_average=os.getloadavg(),
    )


def write_result(path: str, res: dict) -> dict:
    """Write ``res`` as indented JSON (atomically) and say where."""
    from dfmjax.cache import atomic_write_text

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write_text(path, json.dumps(res, indent=2))
    print("wrote", path)
    return res
