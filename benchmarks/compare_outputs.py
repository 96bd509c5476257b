"""Are two retarget output trees identical? Every HDF5 file under A and B, matched by relative path.

    .venv/bin/python -m benchmarks.compare_outputs A B

For each file: the set of members, each dataset's dtype, shape and values (``np.array_equal``), and every
attribute (root, groups and datasets: the same keys, types and values; arrays by dtype, shape and values).
Prints one line per file and exits 1 when any differs or the file sets differ.
"""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np


def _attrs_differ(a: h5py.HLObject, b: h5py.HLObject) -> str | None:
    """What differs between the attributes of ``a`` and ``b`` (None: nothing)."""
    if set(a.attrs) != set(b.attrs):
        return f"attribute keys {sorted(set(a.attrs) ^ set(b.attrs))}"
    for k in a.attrs:
        x, y = a.attrs[k], b.attrs[k]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype != y.dtype or x.shape != y.shape or not np.array_equal(x, y):
                return f"attribute {k}"
        elif type(x) is not type(y) or x != y:
            return f"attribute {k}: {x!r} != {y!r}"
    return None


def _members(f: h5py.File) -> dict[str, h5py.HLObject]:
    out: dict[str, h5py.HLObject] = {}
    f.visititems(lambda name, obj: out.__setitem__(name, obj))
    return out


def compare_file(a: Path, b: Path) -> tuple[int, list[str]]:
    """(number of datasets, what differs) for two HDF5 files."""
    problems: list[str] = []
    n = 0
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        if (d := _attrs_differ(fa, fb)) is not None:
            problems.append(f"/: {d}")
        ma, mb = _members(fa), _members(fb)
        if set(ma) != set(mb):
            problems.append(f"members {sorted(set(ma) ^ set(mb))}")
        for name in sorted(set(ma) & set(mb)):
            x, y = ma[name], mb[name]
            if (d := _attrs_differ(x, y)) is not None:
                problems.append(f"{name}: {d}")
            if isinstance(x, h5py.Dataset):
                n += 1
                u, v = x[()], y[()]
                if x.dtype != y.dtype or np.shape(u) != np.shape(v) or not np.array_equal(u, v):
                    problems.append(f"{name}: data")
    return n, problems


def main(argv: list[str] | None = None) -> int:
    a, b = map(Path, (argv if argv is not None else sys.argv[1:])[:2])
    files = sorted(p.relative_to(a) for p in a.rglob("*.h5"))
    other = sorted(p.relative_to(b) for p in b.rglob("*.h5"))
    if not files or files != other:
        print(f"different file sets: {sorted(set(map(str, files)) ^ set(map(str, other)))}")
        return 1
    bad = 0
    for rel in files:
        n, problems = compare_file(a / rel, b / rel)
        print(f"{rel}: {n} datasets: {'identical' if not problems else '; '.join(problems)}")
        bad += bool(problems)
    print(f"{len(files)} files, all identical" if not bad else f"{bad} of {len(files)} files differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
