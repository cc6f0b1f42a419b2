"""The package as a whole: an import graph without cycles, an import without side effects, the
package list of pyproject.toml, and a wheel that works from another folder (slow)."""

from __future__ import annotations

import ast
import graphlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fruitnet"


def _module_names() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """Module → the package modules it imports, from the source (imports inside functions too).

    ``from a.b import c`` counts as importing ``a.b.c`` when that is a module, else ``a.b``. A
    module importing its own ancestor package (``fruitnet/__init__``) is not an edge: Python runs
    the ancestors' ``__init__`` before any submodule anyway.
    """
    modules = _module_names()

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            for target in targets:
                found = owner(target) if target.startswith("fruitnet") else None
                if found and found != module and not module.startswith(found + "."):
                    graph[module].add(found)
    return graph


def test_no_import_cycles():
    graph = import_graph()
    assert len(graph) > 100 and sum(map(len, graph.values())) > 200  # the graph is real
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        pytest.fail("import cycle: " + " -> ".join(err.args[1]))


def test_the_cycle_check_finds_a_planted_cycle(monkeypatch):
    graph = import_graph()
    graph["fruitnet.structures.detections"].add("fruitnet.harvest.pipeline")  # harvest → it
    with pytest.raises(graphlib.CycleError) as err:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    assert "fruitnet.harvest.pipeline" in err.value.args[1]


def test_layers_point_one_way():
    """The leaves import no other layer; training, evaluation and inference never import the
    layers built on them (benchmark, ablation, harvest, cli)."""
    graph = import_graph()
    rules = {
        "fruitnet.structures": ("fruitnet.structures", "fruitnet.errors"),
        "fruitnet.ops": ("fruitnet.ops",),
        "fruitnet.errors": (),
    }
    for prefix, allowed in rules.items():
        for module, deps in graph.items():
            if module == prefix or module.startswith(prefix + "."):
                bad = [d for d in deps if not d.startswith(allowed)]
                assert not bad, f"{module} imports {bad}"
    upper = ("fruitnet.benchmark", "fruitnet.ablation", "fruitnet.harvest", "fruitnet.cli")
    lower = (
        "fruitnet.models",
        "fruitnet.data",
        "fruitnet.engine",
        "fruitnet.evaluation",
        "fruitnet.inference",
        "fruitnet.export",
        "fruitnet.heads",
        "fruitnet.backbones",
    )
    for module, deps in graph.items():
        if module.startswith(lower):
            assert not [d for d in deps if d.startswith(upper)], (module, deps)


def _python(code: str, cwd: Path | None = None, env: dict | None = None) -> str:
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=600, cwd=cwd, env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_import_fruitnet_has_no_side_effects():
    """``import fruitnet`` loads nothing heavy; importing every subpackage (after the third-party
    libraries, whose own imports may touch the environment) changes neither ``os.environ``, nor
    torch's thread count, nor matplotlib's backend."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_WAIT_POLICY", "NO_ALBUMENTATIONS_UPDATE", "MPLBACKEND")}  # fmt: skip
    out = _python(
        """
        import json, os, sys
        import fruitnet
        lazy = sorted({"torch", "cv2", "matplotlib", "albumentations"} & set(sys.modules))
        import cv2, matplotlib, torch, torchvision  # third-party imports first
        env = dict(os.environ)
        torch.set_num_threads(1)
        backend = dict.__getitem__(matplotlib.rcParams, "backend")
        import fruitnet.data, fruitnet.engine.trainer, fruitnet.evaluation, fruitnet.inference
        import fruitnet.plots.metrics, fruitnet.plots.training, fruitnet.export, fruitnet.harvest
        import fruitnet.benchmark.speed, fruitnet.ablation.runner, fruitnet.cli
        fruitnet.build_model("yolov8n.yaml")
        changed = sorted(k for k in set(env) | set(os.environ) if env.get(k) != os.environ.get(k))
        print(json.dumps({"lazy": lazy, "changed": changed, "threads": torch.get_num_threads(),
                          "backend": [str(backend),
                                      str(dict.__getitem__(matplotlib.rcParams, "backend"))]}))
    """,
        env=env,
    )
    result = json.loads(out)
    assert result["lazy"] == [], "import fruitnet alone must not load these"
    assert result["changed"] == [], "importing fruitnet changed os.environ"
    assert result["threads"] == 1, "importing fruitnet changed torch's thread count"
    assert result["backend"][0] == result["backend"][1]


def test_configure_cpu_applies_the_wait_policy_only_before_torch_loads():
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = _python(
        """
        import json, os
        import fruitnet
        first = fruitnet.configure_cpu()
        import torch
        second = fruitnet.configure_cpu(threads=1)
        print(json.dumps([first, second, os.environ.get("OMP_WAIT_POLICY"),
                          torch.get_num_threads()]))
    """,
        env=env,
    )
    first, second, policy, threads = json.loads(out)
    assert first["wait_policy_applied"] is True and policy == "PASSIVE"
    assert second["wait_policy_applied"] is False and threads == 1


def _source_packages() -> list[str]:
    found = [".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")]
    return sorted([*found, "fruitnet.configs"])


def test_pyproject_lists_every_package_and_maps_configs_in():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    setuptools = meta["tool"]["setuptools"]
    assert sorted(setuptools["packages"]) == _source_packages()
    assert setuptools["package-dir"] == {"fruitnet.configs": "configs"}
    assert meta["project"]["scripts"]["fruitnet"] == "fruitnet.cli:main"
    assert not (PACKAGE / "configs").exists()  # configs/ stays the one copy


@pytest.mark.slow
def test_wheel_works_from_another_folder(tmp_path):
    wheels, target, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "work"
    work.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", str(ROOT), "-w",
                    str(wheels)], check=True, timeout=600, cwd=tmp_path)  # fmt: skip
    (wheel,) = wheels.glob("fruitnet-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, timeout=600)  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(target), "FRUITNET_HOME": str(tmp_path / "home")}
    out = _python(
        """
        import json
        import fruitnet
        from fruitnet.ablation import run_ablation
        from fruitnet.config import config_root

        model = fruitnet.build_model("yolov8n.yaml", nc=1)
        tiny = [("data", {"synthetic": {"train": 4, "val": 2, "imgsz": 64}}), "epochs=1",
                "imgsz=64", "batch=2", "workers=0", "plots=false", "project=runs"]
        result = fruitnet.train("yolov5n.yaml", tiny)
        rows = run_ablation("faster_se.yaml", "ablation", train=False, log=lambda m: None)
        print(json.dumps({"file": fruitnet.__file__, "configs": str(config_root()),
                          "params": sum(p.numel() for p in model.parameters()),
                          "best": str(result.best),
                          "variants": sorted(r["variant"] for r in rows)}))
    """,
        cwd=work,
        env=env,
    )
    result = json.loads(out.strip().splitlines()[-1])
    assert result["file"].startswith(str(target)) and result["configs"].startswith(str(target))
    assert result["params"] == 3_011_043
    assert (work / result["best"]).is_file()  # trained in the working folder
    assert result["variants"] == ["+C2f-FasterBlock", "+C2f-FasterBlock+SE", "+SE", "baseline"]
    cli = subprocess.run(
        [sys.executable, "-m", "fruitnet", "info", "yolo11n.yaml", "--nc", "1"],
        capture_output=True,
        text=True,
        cwd=work,
        env=env,
        timeout=300,
    )
    assert cli.returncode == 0 and "2,590,035 parameters" in cli.stdout, cli.stderr
    assert (target / "bin" / "fruitnet").is_file()
