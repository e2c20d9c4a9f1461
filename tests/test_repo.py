"""The repository explains itself: no file points outside it, and the design notes the README links exist."""
import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
# Built by concatenation so that this file does not match itself.
FORBIDDEN = ("../" + "shared", "SPEC" + ".md", "/" + "work/")
DESIGN = "docs/design.md"


def _repo_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        pytest.skip(f"not a git checkout: {err}")
    files = [name for name in out.decode().split("\0") if name]
    # docs/design.md is checked even before git tracks it.
    return sorted(set(files) | {DESIGN})


def _text(path: pathlib.Path) -> str | None:
    """The file's text, or None for binary (NUL bytes or not UTF-8) and missing files."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        return None  # deleted in the working tree, or a submodule
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def test_no_file_points_outside_the_repository():
    offences = []
    for name in _repo_files():
        text = _text(ROOT / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            for pattern in FORBIDDEN:
                if pattern in line:
                    offences.append(f"{name}:{number}: mentions {pattern!r}: {line.strip()[:100]}")
    assert not offences, "files refer to paths outside the repository:\n" + "\n".join(offences)


def test_design_notes_exist():
    assert (ROOT / DESIGN).is_file(), f"{DESIGN} is missing"


def test_readme_docs_links_resolve():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    links = set(re.findall(r"(?<![\w/.])docs/[\w./-]*?\.md", readme))
    assert DESIGN in links, f"README.md does not link {DESIGN}"
    missing = sorted(link for link in links if not (ROOT / link).is_file())
    assert not missing, f"README.md links missing files: {missing}"
