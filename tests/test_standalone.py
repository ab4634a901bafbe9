"""The repository stands on its own: a fresh clone needs nothing beside it.

No tracked file may send a reader to documents outside the repository (the model is stated in
``docs/model.md``), and the reference vectors the tests read must be committed in ``tests/data``.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from problems import REFERENCE_DIR, REPO_ROOT

# Built by concatenation so that this file does not contain them itself.
FORBIDDEN: tuple[str, ...] = ("shared" + "/", "MODEL" + ".md")

# Verbatim copies of received files: the one line allowed to name their source document
# (the provenance note of the test vectors, kept byte for byte; see tests/data/README.md).
VERBATIM_NOTE: dict[str, str] = {
    "tests/data/values.json": '"about":',
    "tests/data/beyond.json": '"about":',
}

# What the tree walk skips when git is unavailable: version control, the environment, and
# the generated files that .gitignore keeps out of a clone.
_SKIP_DIRS = frozenset(
    {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis",
     ".benchmarks", ".ipynb_checkpoints", "build", "dist", "out"}
)  # fmt: skip

REFERENCE_FILES: dict[str, tuple[str, ...]] = {
    "values.json": ("path_loss", "los_probability", "dipole_gain_dBi", "network_results"),
    "network.json": ("mbs", "ue"),
    "beyond.json": ("rotary_wing_power_W", "constrained_dp_T240_pf", "two_uavs", "altitude"),
}


def tracked_files() -> list[str]:
    """Paths (relative, POSIX) of the files a clone holds: ``git ls-files``, else a tree walk."""
    try:
        proc = subprocess.run(
            ["git", "ls-files", "-z"],
            cwd=REPO_ROOT,
            capture_output=True,
            check=False,
        )
    except OSError:
        proc = None
    if proc is not None and proc.returncode == 0 and proc.stdout:
        return sorted(p for p in proc.stdout.decode("utf-8").split("\0") if p)
    found = []
    for root, dirs, files in os.walk(REPO_ROOT):
        dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
        for name in files:
            found.append((Path(root) / name).relative_to(REPO_ROOT).as_posix())
    return sorted(found)


def offending_lines(rel: str) -> list[str]:
    """``path:line: text`` of every line of ``rel`` holding a forbidden string."""
    path = REPO_ROOT / rel
    if not path.is_file():  # in the index but deleted from the work tree
        return []
    note = VERBATIM_NOTE.get(rel)
    out = []
    # Bytes, not text: binary files are scanned too, and no decoding can fail.
    for number, line in enumerate(path.read_bytes().split(b"\n"), start=1):
        text = line.decode("utf-8", errors="replace")
        if note is not None and text.lstrip().startswith(note):
            continue
        if any(word in text for word in FORBIDDEN):
            out.append(f"{rel}:{number}: {text.strip()[:160]}")
    return out


def test_no_file_points_outside_the_repository() -> None:
    files = tracked_files()
    assert files, "found no files to check"
    bad = [hit for rel in files for hit in offending_lines(rel)]
    assert not bad, (
        f"{len(bad)} line(s) refer to {' or '.join(FORBIDDEN)}, which a clone does not have; "
        "point to docs/model.md (or tests/data) instead:\n" + "\n".join(bad)
    )


def test_the_verbatim_note_is_the_only_exemption() -> None:
    # The exemption must not hide anything else: exactly one note line per verbatim file.
    for rel, note in VERBATIM_NOTE.items():
        lines = (REPO_ROOT / rel).read_text(encoding="utf-8").splitlines()
        assert sum(line.lstrip().startswith(note) for line in lines) == 1, rel


@pytest.mark.parametrize("name", sorted(REFERENCE_FILES))
def test_reference_vectors_are_committed_and_parse(name: str) -> None:
    path = REFERENCE_DIR / name
    assert path.parent == REPO_ROOT / "tests" / "data"
    assert path.is_file(), f"{path} is missing: the tests read their reference vectors from it"
    data = json.loads(path.read_text(encoding="utf-8"))
    missing = [key for key in REFERENCE_FILES[name] if key not in data]
    assert not missing, f"{path} lacks the key(s) {', '.join(missing)}"
