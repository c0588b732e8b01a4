"""Layers import downward: a static check of every import statement of every package.

Every ``.py`` file of every layer in :data:`LAYERS` is parsed with :mod:`ast`, and every
``import`` / ``from ... import`` anywhere in it is checked: at module level, inside functions and
methods (lazy imports), under ``try`` and under ``if TYPE_CHECKING:``. A type-only import is
treated like any other: it is a dependency of the design (the annotation names a type of that
layer), so it obeys the same table; the table, not the import's position, decides.

:data:`LAYERS` is the one allowed-dependency table. Each layer names the project layers and the
third-party distributions (top-level import names) it may import; the standard library is always
allowed. A module maps to the layer of its longest prefix in the table (``flightsim.envs.p2d`` ->
``flightsim.envs``; ``flightsim.swarm`` -> ``flightsim``). README.md's "Layers" table is rendered
from it (:func:`readme_table`) and checked here, so the two cannot drift apart.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

ANY = ("*",)
"""A layer that may import any third-party package (the command line)."""


@dataclass(frozen=True)
class Layer:
    project: tuple[str, ...]
    """The project layers this one may import (besides itself)."""
    third_party: tuple[str, ...]
    """Top-level import names of the third-party packages it may import (ANY: all)."""
    what: str
    """What the layer is (the README's description)."""


LAYERS: dict[str, Layer] = {
    "flightsim": Layer(
        (),
        ("numpy", "jsbsim", "fcl", "numba", "pymap3d", "pydantic"),
        "the physics core: JSBSim aircraft, world, rays, sensors, swarm, scenarios, episode records and metrics",
    ),
    "flightsim.envs": Layer(
        ("flightsim",),
        ("numpy", "numba", "gymnasium", "pettingzoo"),
        "the RL environments (P2D, Course3D): PettingZoo / Gymnasium APIs over the core",
    ),
    "deploy": Layer(
        ("flightsim",),
        ("numpy", "onnxruntime"),
        "an exported policy where it flies: ONNX loading (onnxruntime, no torch) and spec checks",
    ),
    "autopilot": Layer(
        ("flightsim", "deploy"),
        ("numpy", "pymavlink", "filterpy"),
        "the MAVLink vehicles (SITL), their flight controller and the policy autopilot",
    ),
    "policies": Layer(
        ("flightsim", "flightsim.envs", "deploy"),
        ("numpy", "torch", "gymnasium", "tqdm", "threadpoolctl"),
        "the RL algorithms, training and ONNX export",
    ),
    "ground_station": Layer(
        ("flightsim", "deploy", "autopilot"),
        ("numpy", "pymavlink"),
        "the MAVLink ground station: swarm link, checkpoint sequencing, telemetry logs, live view",
    ),
    "experiments": Layer(
        ("flightsim", "flightsim.envs", "deploy", "policies"),
        ("numpy", "matplotlib", "tqdm", "ray"),
        "the offline experiment pipeline: evaluation, the comparison study, its report, stats, plots, paper data",
    ),
    "swarmcli": Layer(
        ("flightsim", "flightsim.envs", "deploy", "autopilot", "policies", "ground_station", "experiments"),
        ANY,
        "the `swarm` command: argparse and one library call per subcommand",
    ),
}
"""The allowed-dependency table, lowest layer first."""


@dataclass(frozen=True)
class Violation:
    path: str
    line: int
    importer: str
    imported: str
    layer: str
    target: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.layer} -> {self.target} (import {self.imported}) is not allowed"


def layer_of(module: str) -> str | None:
    """The layer of a project module (longest prefix in LAYERS), or None for another package."""
    best = None
    for name in LAYERS:
        if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best)):
            best = name
    return best


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import anywhere in the tree (relative ones resolved).

    ``from pkg import name`` yields ``pkg.name`` where that is a project module, else ``pkg``.
    """
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join([*pkg, base] if base else pkg)
            for a in node.names:
                full = f"{base}.{a.name}"
                sub = ROOT / Path(*full.split("."))
                item = (node.lineno, full if sub.with_suffix(".py").is_file() or sub.is_dir() else base)
                if item not in out:  # from m import a, b: one edge
                    out.append(item)
    return out


def check_source(source: str, path: str, module: str, is_package: bool = False) -> list[Violation]:
    """Every import of one file's source that its layer may not make."""
    layer = layer_of(module)
    assert layer is not None, f"{path}: module {module} is in no layer of LAYERS"
    rules = LAYERS[layer]
    out = []
    std = sys.stdlib_module_names
    for line, imported in imported_modules(ast.parse(source, filename=path), module, is_package):
        top = imported.split(".")[0]
        target = layer_of(imported)
        if target is not None:
            if target != layer and target not in rules.project:
                out.append(Violation(path, line, module, imported, layer, target))
        elif top in (p.split(".")[0] for p in LAYERS):
            out.append(Violation(path, line, module, imported, layer, top))  # a package not in the table
        elif top not in std and rules.third_party != ANY and top not in rules.third_party:
            out.append(Violation(path, line, module, imported, layer, top))
    return out


def project_files() -> list[Path]:
    tops = sorted({name.split(".")[0] for name in LAYERS})
    return sorted(p for top in tops for p in (ROOT / top).rglob("*.py"))


def readme_table() -> str:
    """README.md's "Layers" table, rendered from LAYERS."""
    rows = [
        "| layer (lowest first) | may import (project) | may import (third-party; the standard library always) |",
        "|---|---|---|",
    ]
    for name, rule in LAYERS.items():
        proj = ", ".join(f"`{p}`" for p in rule.project) or "–"
        third = "any" if rule.third_party == ANY else ", ".join(rule.third_party)
        rows.append(f"| `{name}`: {rule.what} | {proj} | {third} |")
    return "\n".join(rows)


def test_every_import_goes_down() -> None:
    violations = []
    for path in project_files():
        rel = path.relative_to(ROOT).as_posix()
        violations += check_source(path.read_text(), rel, module_name(path), path.name == "__init__.py")
    assert not violations, "upward or undeclared imports:\n" + "\n".join(map(str, violations))


def test_every_package_has_a_layer() -> None:
    # a new top-level package must be placed in the table (and so in the README) before it is used
    tops = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests"}
    assert tops <= {name.split(".")[0] for name in LAYERS}, f"packages without a layer: {tops - set(LAYERS)}"


def test_layer_table_is_acyclic_and_downward() -> None:
    order = list(LAYERS)
    for name, rule in LAYERS.items():
        for p in rule.project:
            assert p in LAYERS, f"{name} names an unknown layer {p}"
            assert order.index(p) < order.index(name), f"{name} may import {p}, which is not below it"


def test_readme_mirrors_the_table() -> None:
    text = (ROOT / "README.md").read_text()
    start, end = "<!-- layers: begin -->\n", "\n<!-- layers: end -->"
    assert start in text and end in text, "README.md has no layers table between its markers"
    block = text[text.index(start) + len(start) : text.index(end)]
    assert block.strip() == readme_table(), "README.md's layers table differs from LAYERS; replace it with:\n" + (
        readme_table()
    )


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of a module graph (its strongly connected components of two or more modules)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def module_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (any import, as the layer check reads them)."""
    raw = {}
    for path in project_files():
        mod = module_name(path)
        tree = ast.parse(path.read_text(), filename=str(path))
        raw[mod] = {m for _, m in imported_modules(tree, mod, path.name == "__init__.py")}

    def known(m: str) -> str:
        while m and m not in raw:
            m = m.rpartition(".")[0]
        return m

    return {k: {known(m) for m in v} - {"", k} for k, v in raw.items()}


def test_no_import_cycles() -> None:
    # within a layer too: modules that import each other (even type-only) are one module in two files
    cycles = import_cycles(module_graph())
    assert not cycles, "modules that import each other: " + "; ".join(" <-> ".join(c) for c in cycles)


# --- the check itself must be able to fail -----------------------------------------------------------


@pytest.mark.parametrize(
    ("module", "source", "line", "edge"),
    [
        ("flightsim.swarm", "import numpy\ndef f():\n    import torch.nn\n", 3, "flightsim -> torch"),
        (
            "flightsim.swarm",
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from autopilot import vehicle\n",
            3,
            "flightsim -> autopilot",
        ),
        ("flightsim.envs.p2d", "from ground_station.link import GcsLink\n", 1, "flightsim.envs -> ground_station"),
        ("autopilot.policy_pilot", "def load():\n    from policies.train import train\n", 2, "autopilot -> policies"),
        ("autopilot.vehicle", "try:\n    import gymnasium\nexcept ImportError:\n    gymnasium = None\n", 2,
         "autopilot -> gymnasium"),
        ("deploy.onnx_policy", "from . import spec\nfrom ..autopilot import sitl\n", 2, "deploy -> autopilot"),
        ("flightsim.world", "import swarmcli_plugin\nimport uavswarm_extra\n", 1, "flightsim -> swarmcli_plugin"),
    ],
)
def test_the_check_finds_a_forbidden_import(module: str, source: str, line: int, edge: str) -> None:
    # a synthetic source with one forbidden import (nested, type-only, relative, ...) must fail
    found = check_source(source, "synthetic.py", module)
    assert found, f"the check missed {edge}"
    assert str(found[0]).startswith(f"synthetic.py:{line}: {edge} "), str(found[0])


def test_the_check_allows_what_the_table_allows() -> None:
    src = "import math\nimport numpy as np\nfrom flightsim.swarm import Swarm\nfrom . import ekf\n"
    assert check_source(src, "synthetic.py", "autopilot.vehicle") == []


def test_the_cycle_check_finds_a_cycle() -> None:
    graph = {"a.telemetry": {"a.vehicle"}, "a.vehicle": {"a.telemetry", "a.wire"}, "a.wire": set()}
    assert import_cycles(graph) == [["a.telemetry", "a.vehicle"]]
