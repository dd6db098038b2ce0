"""The header every stored benchmark result carries, and the one writer that puts it there.

Each file under ``benchmarks/results/`` (and ``benchmarks/studies/results/``) opens with a
``provenance`` object: the commit (and whether the tree had uncommitted changes), the date
(UTC), the CPU (its model name, vendor, family, model and stepping numbers as
``/proc/cpuinfo`` gives them, and the flags that decide how fast the CNNs train here: FMA,
AVX2, AVX-512, AVX512-VNNI, AVX512-BF16, AMX), the core count, Python's and torch's
versions and the command that wrote the file. Timings from different CPUs are not
comparable; this is how a reader tells them apart, and a doc names a CPU by these fields
(``AMD EPYC (family 26 model 2; AVX512-BF16, no AMX)``), never by a generation the file does
not state. Scripts call :func:`write_result`; nothing else writes a result file.

``benchmarks/studies/`` scripts import this module after putting ``benchmarks/`` on
``sys.path`` (they run as plain scripts, not as a package).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from brakedist.io import write_json

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
STUDY_RESULTS = ROOT / "benchmarks" / "studies" / "results"
#: /proc/cpuinfo flags recorded with every result (Linux names).
CPU_FLAGS = (
    "fma",
    "avx2",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)
#: /proc/cpuinfo fields that name the CPU exactly (the model name alone may be "AMD EPYC").
CPU_IDS = {
    "vendor_id": "vendor",
    "cpu family": "family",
    "model": "model_number",
    "stepping": "stepping",
}
UNKNOWN = "unknown"


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty off Linux)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if not line.strip():
                    break  # the first processor's block ends at the first blank line
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def cpu() -> dict[str, Any]:
    """The CPU's model name, vendor, family/model/stepping and the flags in :data:`CPU_FLAGS`.

    ``unknown`` where /proc/cpuinfo does not say (off Linux). Family and model are the
    numbers the vendor documents (AMD family 26 is Zen 5, family 25 Zen 3/4; Intel family 6
    model 143 Sapphire Rapids): a reader maps them, the file states only what it read.
    """
    info = _cpuinfo()
    flags = set(info["flags"].split()) if "flags" in info else None
    ids = {name: info.get(key, UNKNOWN) for key, name in CPU_IDS.items()}
    for name in ("family", "model_number", "stepping"):
        if ids[name].isdigit():
            ids[name] = int(ids[name])
    return {
        "model": info.get("model name") or platform.processor() or UNKNOWN,
        **ids,
        "cores": os.cpu_count(),
        "flags": {f: (f in flags) if flags is not None else UNKNOWN for f in CPU_FLAGS},
    }


def cpu_kind(c: dict[str, Any]) -> str:
    """A stored ``cpu`` header in words, from what it records: vendor, family/model, flags.

    ``AMD EPYC (family 26 model 2; AVX512-BF16, no AMX)``; a file stored before family and
    model were recorded gives ``AMD EPYC (AVX512-BF16, no AMX)``. No generation is guessed.
    """
    flags = c.get("flags", {})
    if flags.get("amx_bf16") is True:
        kind = "AMX-BF16"
    elif flags.get("avx512_bf16") is True:
        kind = "AVX512-BF16, no AMX"
    elif flags.get("avx512f") is True:
        kind = "AVX-512 without BF16"
    elif flags.get("avx2") is True:
        kind = "AVX2 only, no AVX-512"
    else:
        kind = "no AVX2"
    fam, mod = c.get("family"), c.get("model_number")
    ids = f"family {fam} model {mod}; " if isinstance(fam, int) and isinstance(mod, int) else ""
    return f"{c.get('model', UNKNOWN).split(' (')[0]} ({ids}{kind})"


def cpu_tag() -> str:
    """A short name for this CPU's fastest matrix path, for result file names.

    ``amx`` (AMX-BF16), ``avx512_bf16``, ``avx512``, ``avx2`` or ``cpu``: a timing belongs
    to the kind of CPU it was taken on, so its file says which.
    """
    flags = cpu()["flags"]
    for tag, flag in (
        ("amx", "amx_bf16"),
        ("avx512_bf16", "avx512_bf16"),
        ("avx512", "avx512f"),
        ("avx2", "avx2"),
    ):
        if flags[flag] is True:
            return tag
    return "cpu"


def cars_label(cars: list[int]) -> str:
    """Car seeds as a file name part: runs of 3 or more as ``a-b``, the rest joined by ``_``.

    ``[0, 3, 8]`` -> ``0_3_8``; ``[0, 1, 49, 50, 51]`` -> ``0_1_49-51``.
    """
    seeds, parts, i = sorted(set(cars)), [], 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        if j - i >= 2:
            parts.append(f"{seeds[i]}-{seeds[j]}")
        else:
            parts.extend(str(s) for s in seeds[i : j + 1])
        i = j + 1
    return "_".join(parts)


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return UNKNOWN


def provenance(argv: list[str] | None = None) -> dict[str, Any]:
    """Where and how a result was made, measured now.

    Args:
        argv: the command line to record (default ``sys.argv``); the script's path is
            written relative to the repository.

    Returns:
        The ``provenance`` header: commit, dirty, date, cpu, python, torch, command.
    """
    argv = list(sys.argv if argv is None else argv)
    if argv:
        script = Path(argv[0]).resolve()
        if script.is_relative_to(ROOT):
            argv[0] = str(script.relative_to(ROOT))
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "commit": _git("rev-parse", "--short", "HEAD") or UNKNOWN,
        "dirty": UNKNOWN if status is None else bool(status),
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cpu": cpu(),
        "python": platform.python_version(),
        "torch": _version("torch"),
        "command": shlex.join(["python", *argv]),
    }


def write_result(path: str | Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as JSON to ``path`` (atomically), the provenance header first.

    Args:
        path: the result file; its folder is created.
        record: the script's figures (a ``provenance`` key in it is replaced).

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {k: v for k, v in record.items() if k != "provenance"}
    write_json(path, {"provenance": provenance(), **body})
    return path
