"""The layout holds: no module reads another's private attributes, and envs/ sits below dspear_jax/ and experiments/.

Read from the source by ``ast``; nothing is imported.
"""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("envs", "dspear_jax", "experiments", "benchmarks")
# Private names of libraries that the code must read, where the library offers no public way (a listed name is
# not checked, whoever's it is: robosuite's ``_model`` and ``_data`` are also private names of experiments/render.py).
THIRD_PARTY = {
    "_impl": "mujoco.mjx.Data: MJX keeps contacts and constraint rows there",
    **dict.fromkeys(("_while_loop_scan", "_rescale", "_linesearch", "_update_constraint", "_update_gradient"),
                    "mujoco.mjx's solver, which envs/solver.py unrolls"),
    "_COLLISION_FUNC": "mujoco.mjx's collider table, whose box and mesh entries envs/contact_points.py swaps",
    **dict.fromkeys(("_model", "_data"), "robosuite's MjSim wrappers: the mujoco.MjModel/MjData they hold"),
    **dict.fromkeys(("_check_success", "_check_grasp", "_gripper_to_target", "_gripper_to_handle", "_obs_cache",
                     "_observables", "_get_observations", "_ref_joint_pos_indexes"),
                    "robosuite's task internals, which the check path (envs/robosuite_env.py) reads"),
}


def _modules() -> dict[str, ast.Module]:
    return {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): ast.parse(p.read_text())
            for package in PACKAGES for p in sorted((ROOT / package).glob("*.py"))}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _defined(tree: ast.Module) -> set[str]:
    """The private names a module defines: functions, classes, names it assigns (module or class level), and
    attributes it sets on ``self``/``cls``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)
              and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
            names.add(node.attr)
    return {name for name in names if _private(name)}


def private_reads(modules: dict[str, ast.Module]) -> list[str]:
    """``module:line: expression`` for each ``x._name`` where ``x`` is not ``self``/``cls`` and ``_name`` is not
    the module's own (defined there and in no other module) nor a listed library's (``THIRD_PARTY``)."""
    defined = {name: _defined(tree) for name, tree in modules.items()}
    found = []
    for module, tree in modules.items():
        others = set().union(*(names for m, names in defined.items() if m != module))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            own = node.attr in defined[module] and node.attr not in others
            if not own and node.attr not in THIRD_PARTY:
                found.append(f"{module}:{node.lineno}: {ast.unparse(node)}")
    return sorted(found)


def _imports(tree: ast.Module) -> list[tuple[str, list[str]]]:
    """(module, names) of every import, at the top or inside a function; ``import a.b`` gives ("a.b", [])."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.module, [alias.name for alias in node.names]))
    return found


def _library(tree: ast.Module) -> ast.Module:
    """The module without its command-line entry point ``main`` (``python -m envs.fidelity`` loads trained policies
    through dspear_jax: the entry point's import, not the library's)."""
    return ast.Module([node for node in tree.body if not (isinstance(node, ast.FunctionDef) and node.name == "main")],
                      type_ignores=[])


def upward_imports(modules: dict[str, ast.Module]) -> list[str]:
    """envs/ modules whose library code imports dspear_jax/ or experiments/, and modules that ``envs/__init__``
    loads (directly or through others) which import a name of the ``envs`` package itself back
    (``from envs import make``)."""
    found = []
    for module, tree in modules.items():
        if module.split(".")[0] == "envs":
            found += [f"{module} imports {target} {names or ''}" for target, names in _imports(_library(tree))
                      if target.split(".")[0] in ("dspear_jax", "experiments")]
    envs_modules = {m for m in modules if m.startswith("envs.")}

    def loads(module: str) -> set[str]:
        out = set()
        for target, names in _imports(modules[module]):
            out |= {target} & envs_modules
            if target == "envs":
                out |= {f"envs.{n}" for n in names} & envs_modules
        return out

    loaded, todo = set(), ["envs"]
    while todo:
        for dep in loads(todo.pop()) - loaded:
            loaded.add(dep)
            todo.append(dep)
    for module in sorted(loaded):
        for target, names in _imports(modules[module]):
            back = [n for n in names if f"envs.{n}" not in envs_modules] if target == "envs" else []
            if back or (target == "envs" and not names):
                found.append(f"{module} (loaded by envs/__init__) imports envs.{', '.join(back) or '__init__'}")
    return found


def test_no_module_reads_another_modules_private_attribute():
    """What a module keeps private stays there (regression: envs/native.py read MjxEnv's ``_arm_qpos`` and
    re-ran its private functions; benchmarks/ patched ``NativeEnv._start``)."""
    offences = private_reads(_modules())
    assert not offences, "private attributes read from another module:\n" + "\n".join(offences)


def test_envs_sits_below_dspear_jax_and_experiments():
    """envs/ imports neither dspear_jax/ nor experiments/, and nothing envs/__init__ loads imports it back
    (regression: envs/mjx_env.py's shape check from dspear_jax, envs/native.py's ``Stepped`` and ``make``)."""
    offences = upward_imports(_modules())
    assert not offences, "\n".join(offences)
