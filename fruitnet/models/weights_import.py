"""Import Ultralytics (YOLOv8/10/11/12) and YOLOv5 ``.pt`` checkpoints without running them.

Such checkpoints pickle whole ``nn.Module`` trees (``ultralytics.nn.tasks.DetectionModel``,
``models.yolo.Model``), so ``torch.load(weights_only=True)`` refuses them and a plain
``torch.load`` would import and execute the checkpoint's code. Here the torch zip archive is read
with :mod:`zipfile` and its ``data.pkl`` with :class:`RestrictedUnpickler`, whose ``find_class``

* rebuilds only tensors and storages (``torch._utils._rebuild_tensor_v2``,
  ``_rebuild_parameter``, ``torch.*Storage``) with fruitnet's own functions, plus a few inert
  containers (``collections.OrderedDict``, ``builtins.set`` …);
* refuses, naming it, every GLOBAL of a dangerous module (``os``, ``posix``, ``subprocess``,
  ``builtins``, ``importlib``, ``torch`` functions, …) and every other function-like
  (lower-case) name: nothing it names is ever imported or called;
* maps every other class (``ultralytics.nn.modules.conv.Conv``, ``torch.nn.Conv2d``, …) to an
  inert placeholder that only records the state pickle gives it.

The module tree is then walked as plain data (``_parameters``, ``_buffers``, ``_modules``) into a
state dict, matched by name and shape to a fruitnet model (whose keys follow Ultralytics) and
saved as a fruitnet checkpoint.
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from fruitnet.errors import ImportWeightsError, UnsafeCheckpointError
from fruitnet.models.builder import build_model
from fruitnet.models.checkpoint import save_checkpoint

STORAGE_DTYPES = {
    "FloatStorage": torch.float32, "HalfStorage": torch.float16, "DoubleStorage": torch.float64,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8,
    "BoolStorage": torch.bool, "UntypedStorage": torch.uint8,
}  # fmt: skip
DENIED_MODULES = {
    "os", "posix", "nt", "subprocess", "sys", "builtins", "shutil", "socket",
    "importlib", "runpy", "pickle", "_pickle", "marshal", "code", "codeop", "ctypes", "pty",
    "webbrowser", "platform", "multiprocessing", "threading", "signal", "asyncio", "functools",
    "operator", "types", "io", "tempfile", "glob", "dill", "cloudpickle", "inspect", "pdb",
    "timeit", "trace", "gc", "weakref", "http", "urllib", "requests", "zipimport", "pkgutil",
}  # fmt: skip
PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}
SAFE_BUILTINS = {"set", "frozenset", "slice", "complex", "bytearray", "range"}
INERT_FUNCTIONS = {  # data constructors recorded as placeholders (never called)
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
}  # fmt: skip
#: Ultralytics classes whose names start in lower case, which the function-like test would refuse:
#: the YOLOv10 head and the loss objects YOLOv10 checkpoints pickle (recorded inert, like any
#: other class).
LOWERCASE_CLASSES = {
    ("ultralytics.nn.modules.head", "v10Detect"), ("ultralytics.utils.loss", "v10DetectLoss"),
    ("ultralytics.utils.loss", "v8DetectionLoss"),
}  # fmt: skip


class Inert:
    """Placeholder for a pickled class: records constructor arguments and state, runs nothing."""

    _qualname = "?"

    def __new__(cls, *args: Any, **kwargs: Any) -> Inert:
        obj = object.__new__(cls)
        object.__setattr__(obj, "_pickle_args", args)
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            object.__setattr__(self, "_pickle_state", state)

    def __repr__(self) -> str:
        return f"<inert {self._qualname}>"


def _inert_class(module: str, name: str) -> type:
    return type(name, (Inert,), {"_qualname": f"{module}.{name}", "__module__": "inert"})


def _rebuild_tensor(storage, offset, size, stride, *_ignored) -> torch.Tensor:
    if not isinstance(storage, torch.Tensor):
        raise UnsafeCheckpointError("tensor rebuilt from something that is not a storage")
    out = torch.empty(0, dtype=storage.dtype)
    return out.set_(storage.untyped_storage(), int(offset), tuple(size), tuple(stride))


def _rebuild_parameter(data, *_ignored) -> torch.Tensor:
    return data


def _rebuild_from_type_v2(func, _new_type, args, _state) -> Any:
    if func not in (_rebuild_tensor, _rebuild_parameter):
        raise UnsafeCheckpointError(f"_rebuild_from_type_v2 with unexpected function {func!r}")
    return func(*args)


def _reconstructor(cls, base, state) -> Any:
    """``copyreg._reconstructor`` for placeholders and plain builtin bases only."""
    if isinstance(cls, type) and issubclass(cls, Inert):
        return cls()
    if base is object and cls in (dict, list, set):
        return cls() if state is None else cls(state)
    raise UnsafeCheckpointError(f"copyreg._reconstructor({cls!r}, {base!r}) refused")


class _StorageType:
    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = dtype


TORCH_REBUILDERS = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("torch._tensor", "_rebuild_from_type_v2"): _rebuild_from_type_v2,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("collections", "OrderedDict"): collections.OrderedDict,
}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles a torch ``data.pkl`` building only tensors, containers and inert placeholders.

    Args:
        file: The pickle stream.
        read_record: ``key -> bytes`` of a storage record in the archive (``<root>/data/<key>``).
    """

    def __init__(self, file: io.BufferedIOBase, read_record) -> None:
        super().__init__(file)
        self._read_record = read_record
        self._storages: dict[str, torch.Tensor] = {}
        self.globals_seen: set[str] = set()

    def find_class(self, module: str, name: str) -> Any:
        module = PY2_MODULES.get(module, module)  # protocol 2 writes Python 2 names
        qualname = f"{module}.{name}"
        self.globals_seen.add(qualname)
        if (module, name) in TORCH_REBUILDERS:
            return TORCH_REBUILDERS[(module, name)]
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(STORAGE_DTYPES[name])
        if module == "builtins" and name in SAFE_BUILTINS:
            return {"set": set, "frozenset": frozenset, "slice": slice, "complex": complex,
                    "bytearray": bytearray, "range": range}[name]  # fmt: skip
        if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
            return getattr(torch, name)  # a dtype value, not a callable
        if (module, name) in INERT_FUNCTIONS or (module, name) == ("torch", "device"):
            return _inert_class(module, name)
        if (module, name) in LOWERCASE_CLASSES:
            return _inert_class(module, name)
        root = module.split(".")[0]
        function_like = not name[:1].isupper()
        if root in DENIED_MODULES or (root == "torch" and function_like) or function_like:
            raise UnsafeCheckpointError(
                f"refused to load the checkpoint: it references {qualname!r}, which could run "
                "code on load (never imported or called); only tensors and module state are read"
            )
        return _inert_class(module, name)

    def persistent_load(self, pid: Any) -> torch.Tensor:
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise UnsafeCheckpointError(f"unexpected persistent id {pid!r:.80}")
        storage_type, key, numel = pid[1], str(pid[2]), int(pid[4])
        if not isinstance(storage_type, _StorageType):
            raise UnsafeCheckpointError(f"unexpected storage type {storage_type!r:.80}")
        if key not in self._storages:
            raw = self._read_record(key)
            dtype = storage_type.dtype
            data = (
                torch.frombuffer(bytearray(raw), dtype=dtype)
                if raw
                else torch.empty(0, dtype=dtype)
            )
            if data.numel() < numel:
                raise ImportWeightsError(
                    f"storage {key} holds {data.numel()} values, expected {numel}"
                )
            self._storages[key] = data
        return self._storages[key]


def read_checkpoint(path: str | Path) -> Any:
    """Unpickle a torch zip checkpoint safely (see module docstring); returns inert data.

    Raises:
        ImportWeightsError: Not a torch zip archive (e.g. the pre-1.6 legacy format).
        UnsafeCheckpointError: The pickle refers to code; names it, runs nothing.
    """
    path = Path(path)
    if not path.is_file():
        raise ImportWeightsError(f"{path}: file not found")
    if not zipfile.is_zipfile(path):
        raise ImportWeightsError(
            f"{path}: not a torch zip checkpoint (torch>=1.6 format); legacy or non-torch files "
            "are not imported"
        )
    with zipfile.ZipFile(path) as archive:
        pkl = [n for n in archive.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
        if not pkl:
            raise ImportWeightsError(f"{path}: zip archive without a torch data.pkl record")
        root = pkl[0].split("/")[0]
        order = (
            archive.read(f"{root}/byteorder").decode()
            if f"{root}/byteorder" in archive.namelist()
            else "little"
        )  # noqa: E501
        if order != "little":
            raise ImportWeightsError(f"{path}: big-endian checkpoints are not supported")

        def read_record(key: str) -> bytes:
            return archive.read(f"{root}/data/{key}")

        with archive.open(pkl[0]) as fh:
            return RestrictedUnpickler(io.BytesIO(fh.read()), read_record).load()


def module_state_dict(obj: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    """``state_dict()`` of an inert module tree (persistent parameters and buffers, in order)."""
    state = getattr(obj, "__dict__", {})
    out: dict[str, torch.Tensor] = {}
    skip = set(state.get("_non_persistent_buffers_set") or ())
    for group in ("_parameters", "_buffers"):
        for name, tensor in (state.get(group) or {}).items():
            if isinstance(tensor, torch.Tensor) and name not in skip:
                out[prefix + name] = tensor
    for name, child in (state.get("_modules") or {}).items():
        if child is not None:
            out.update(module_state_dict(child, f"{prefix}{name}."))
    return out


def find_model(data: Any) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The model state dict and its attributes (``names``, ``yaml``, ``args``) in a checkpoint.

    Accepts Ultralytics/YOLOv5 dicts (``ema`` or ``model`` holding a module), a bare pickled
    module, ``{"state_dict": …}``/``{"model": state_dict}`` and plain state dicts.
    """
    candidates = []
    if isinstance(data, dict):
        candidates += [
            data.get(k) for k in ("ema", "model", "state_dict") if data.get(k) is not None
        ]
    candidates.append(data)
    for obj in candidates:
        if isinstance(obj, Inert):
            state = module_state_dict(obj)
            if state:
                return state, dict(obj.__dict__)
        elif (
            isinstance(obj, dict) and obj and all(isinstance(v, torch.Tensor) for v in obj.values())
        ):
            return dict(obj), {}
    raise ImportWeightsError("no model tensors found (expected a pickled model or a state dict)")


@dataclass
class ImportReport:
    """What matched when a foreign checkpoint was loaded into a fruitnet model."""

    matched: list[str] = field(default_factory=list)
    shape_mismatch: list[tuple[str, tuple, tuple]] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    source_names: dict[int, str] | None = None

    def summary(self) -> str:
        total = len(self.matched) + len(self.shape_mismatch) + len(self.missing)
        lines = [f"matched {len(self.matched)}/{total} fruitnet tensors by name and shape"]
        if self.shape_mismatch:
            first = self.shape_mismatch[0]
            lines.append(
                f"{len(self.shape_mismatch)} shape mismatches kept at init "
                f"(e.g. {first[0]}: checkpoint {first[1]} vs model {first[2]})"
            )
        if self.missing:
            lines.append(f"{len(self.missing)} missing in the checkpoint (e.g. {self.missing[0]})")
        if self.unexpected:
            lines.append(
                f"{len(self.unexpected)} checkpoint tensors unused (e.g. {self.unexpected[0]})"
            )
        return "; ".join(lines)


def load_into(model: torch.nn.Module, source: dict[str, torch.Tensor]) -> ImportReport:
    """Copy tensors matching by name and shape into ``model`` (cast to its dtype); report all."""
    report = ImportReport()
    target = model.state_dict()
    with torch.no_grad():
        for name, tensor in target.items():
            if name not in source:
                report.missing.append(name)
            elif tuple(source[name].shape) != tuple(tensor.shape):
                report.shape_mismatch.append((name, tuple(source[name].shape), tuple(tensor.shape)))
            else:
                tensor.copy_(source[name].to(tensor.dtype))
                report.matched.append(name)
    report.unexpected = [k for k in source if k not in target]
    return report


def import_weights(
    src: str | Path,
    config: str | Path,
    out: str | Path | None = None,
    nc: int | None = None,
    min_match: float = 0.5,
) -> tuple[torch.nn.Module, ImportReport]:
    """Build ``config`` and load an Ultralytics/YOLOv5 checkpoint into it; optionally save it.

    Args:
        src: The foreign ``.pt`` file.
        config: The matching fruitnet model YAML (``yolov8n.yaml``, ``yolov5n.yaml`` …).
        out: Where to write the fruitnet checkpoint (:func:`save_checkpoint`); None: don't.
        nc: Classes of the fruitnet model (default: the checkpoint's, else the YAML's). With a
            different ``nc`` the class-output convolutions stay at their initialisation.
        min_match: Minimum fraction of the model's tensors that must match.

    Raises:
        UnsafeCheckpointError, ImportWeightsError: See :func:`read_checkpoint`; also when too few
            tensors match (wrong config).
    """
    state, attrs = find_model(read_checkpoint(src))
    names = attrs.get("names")
    if isinstance(names, (list, tuple)):
        names = dict(enumerate(names))
    names = {int(k): str(v) for k, v in names.items()} if isinstance(names, dict) else None
    nc = nc if nc is not None else (len(names) if names else None)
    use_names = names if names and nc == len(names) else None
    model = build_model(str(config), nc=nc, names=use_names)
    report = load_into(model, state)
    report.source_names = names
    n_model = len(model.state_dict())
    if len(report.matched) < min_match * n_model:
        raise ImportWeightsError(
            f"{src}: only {len(report.matched)}/{n_model} tensors match {config} by name and "
            f"shape ({report.summary()}); is it the right config and scale?"
        )
    model.eval()
    if out is not None:
        args = attrs.get("args")
        imgsz = args.get("imgsz", 640) if isinstance(args, dict) else 640
        save_checkpoint(out, {
            "model_yaml": model.config(), "names": dict(model.names),
            "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "imgsz": int(imgsz) if isinstance(imgsz, int) else 640, "epoch": -1,
            "best_fitness": None, "train_cfg": None, "optimizer": None, "ema": None,
            "updates": 0, "metrics": {}, "imported_from": str(src),
            "import_report": report.summary(),
        })  # fmt: skip
    return model, report
