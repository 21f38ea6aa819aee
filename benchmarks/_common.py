"""Shared bits of the benchmark scripts: run metadata and writing a result JSON."""

import datetime
import json
import os
import platform
import sys


def peak_rss_gb() -> float:
    """This process's own peak resident memory, GB.

    ``VmHWM`` of ``/proc/self/status`` belongs to the running image alone. Linux's
    ``ru_maxrss`` survives ``exec`` (a child started by fork + exec reports at least the
    parent's size at the fork), and ``RUSAGE_CHILDREN`` is the largest of all waited-for
    children, so neither measures one child; ``ru_maxrss`` is only the fallback where
    ``/proc`` is missing."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0**2  # kB
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0**2  # KiB on Linux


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


def write_report(results_dir: str, stem: str, doc: dict, lines: list) -> None:
    """A rendered report: ``<stem>.json`` (``doc``) and ``<stem>.md`` (``lines`` and the line
    naming ``doc["command"]``), both written atomically, the Markdown echoed."""
    import json
    import os

    from dfmjax.cache import atomic_write_text

    lines = list(lines) + ["", f"Rendered by `{doc['command']}`."]
    atomic_write_text(os.path.join(results_dir, f"{stem}.json"), json.dumps(doc, indent=1))
    atomic_write_text(os.path.join(results_dir, f"{stem}.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
