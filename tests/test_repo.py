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


PACKAGES = ("dspear_jax", "experiments", "envs")


def imports_between_modules() -> dict[str, set[str]]:
    """module -> the modules of PACKAGES it imports, at its top or inside a function (``from pkg import mod`` counts
    as importing ``pkg.mod`` where that is a module)."""
    import ast

    modules = {".".join(p.relative_to(ROOT).with_suffix("").parts): p for pkg in PACKAGES for p in (ROOT / pkg).glob("*.py")}
    modules = {name.removesuffix(".__init__"): path for name, path in modules.items()}
    graph = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found |= {f"{node.module}.{a.name}" for a in node.names}
        graph[name] = {m for m in found if m in modules and m != name and m not in PACKAGES}
    return graph


def test_no_import_circles():
    """No module of dspear_jax/, experiments/ or envs/ imports one that imports it back, directly or through
    others (regression: cli -> render -> cli/evaluate -> cli, and train -> group -> train)."""
    graph = imports_between_modules()
    assert "experiments.cli" in graph and "experiments.rundir" in graph["experiments.cli"]  # the reader works
    circles = []

    def visit(module, path):
        for dep in sorted(graph[module]):
            if dep == path[0]:
                circles.append(" -> ".join(path + [dep]))
            elif dep not in path and dep > path[0]:  # each circle once, from its smallest module
                visit(dep, path + [dep])

    for module in sorted(graph):
        visit(module, [module])
    assert not circles, circles


def test_every_command_line_names_the_module_to_run():
    """`--help` shows how to run a command (`python -m experiments.paper`), not the file argparse would name."""
    missing = []
    for package in ("experiments", "benchmarks", "envs", "dspear_jax"):
        for path in sorted((ROOT / package).glob("*.py")):
            text = path.read_text()
            module = f"{package}.{path.stem}"
            if "ArgumentParser(" in text and f'prog="python -m {module}"' not in text:
                missing.append(module)
    assert not missing, f"argparse parsers without prog='python -m MODULE': {missing}"


def test_readme_set_up_reads_smoke_then_main_job_then_tests_without_provenance():
    """A user's first steps: the one-minute smoke before the hours-long main job, then the tests (the command
    .ci/run runs, as written); commit hashes, session numbers and artefact file names live in benchmarks/NOTES.md."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    set_up = readme[readme.index("## Set-up on a fresh machine"):readme.index("## Usage")]
    smoke, main_job = set_up.find("--out runs/smoke"), set_up.find("python -m experiments.lift --seeds 5\n")
    tests = set_up.find('    pip install -e ".[test]" && pytest -q\n')
    assert -1 < smoke < main_job < tests, (smoke, main_job, tests)
    provenance = re.findall(r"\b[0-9a-f]{7,40}\b|\bsession\w*|\b\w+\.json\b", set_up)
    assert not provenance, provenance
