"""Dataset configuration: the Ultralytics data YAML and the image lists it points to.

The YAML has ``path`` (dataset root, relative to the YAML's folder), ``train``, ``val`` and an
optional ``test`` (each a folder, a ``.txt`` list of images, a COCO ``.json`` file, or a list of
those, relative to ``path``) and ``names`` (a list or an ``{id: name}`` mapping).

Example:
    >>> cfg = load_data_config("orchard/data.yaml")  # doctest: +SKIP
    >>> cfg.nc, cfg.names
    (1, {0: 'apple'})
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fruitnet.data.images import folder_images, is_image
from fruitnet.data.synthetic import CLASSES, ensure_default_dataset, fruitnet_home, generate_dataset
from fruitnet.errors import DataConfigError

SPLITS = ("train", "val", "test")


@dataclass
class DataConfig:
    """A resolved data YAML.

    Attributes:
        path: Dataset root (absolute).
        train: Sources of the training split (folders, ``.txt`` lists or COCO ``.json`` files).
        val: Sources of the validation split.
        test: Sources of the test split (may be empty).
        names: Class id → name.
        nc: Number of classes.
        source: The YAML file the config was read from (``None`` when built in code).
    """

    path: Path
    train: list[Path]
    val: list[Path]
    test: list[Path] = field(default_factory=list)
    names: dict[int, str] = field(default_factory=dict)
    nc: int = 0
    source: Path | None = None

    def split(self, name: str) -> list[Path]:
        """The sources of split ``name`` (``train``, ``val`` or ``test``)."""
        if name not in SPLITS:
            raise DataConfigError(f"unknown split {name!r}; expected one of {SPLITS}")
        sources = getattr(self, name)
        if not sources:
            raise DataConfigError(f"{self.source or 'data config'}: split {name!r} is not defined")
        return sources


def _parse_names(raw: object, source: Path) -> dict[int, str]:
    if isinstance(raw, list):
        names = {i: str(n) for i, n in enumerate(raw)}
    elif isinstance(raw, dict):
        try:
            names = {int(k): str(v) for k, v in raw.items()}
        except (TypeError, ValueError) as err:
            raise DataConfigError(f"{source}: 'names' keys must be integers ({err})") from None
    else:
        raise DataConfigError(f"{source}: 'names' must be a list or a mapping, got {raw!r}")
    if not names:
        raise DataConfigError(f"{source}: 'names' is empty")
    if sorted(names) != list(range(len(names))):
        raise DataConfigError(f"{source}: 'names' ids must be 0..nc-1, got {sorted(names)}")
    return dict(sorted(names.items()))


def _resolve_sources(raw: object, root: Path, key: str, source: Path) -> list[Path]:
    entries = raw if isinstance(raw, list) else [raw]
    out = []
    for entry in entries:
        if not isinstance(entry, str | os.PathLike):
            raise DataConfigError(f"{source}: '{key}' entries must be paths, got {entry!r}")
        p = Path(entry).expanduser()
        p = p if p.is_absolute() else root / p
        if not p.exists():
            raise DataConfigError(f"{source}: '{key}' path not found: {p}")
        out.append(p.resolve())
    return out


def load_data_config(path: str | os.PathLike) -> DataConfig:
    """Read and check an Ultralytics-format data YAML.

    Args:
        path: The YAML file.

    Returns:
        The resolved :class:`DataConfig`; every listed folder/file exists.

    Raises:
        DataConfigError: Missing file, invalid YAML, a missing key, or a path that does not exist
            (the one-line message names the YAML and the key/folder).
    """
    source = Path(path).expanduser().resolve()
    if not source.is_file():
        raise DataConfigError(f"data config not found: {source}")
    try:
        raw = yaml.safe_load(source.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise DataConfigError(f"{source}: not a text file (cannot decode it as UTF-8)") from None
    except yaml.YAMLError as err:
        first = str(err).strip().splitlines()[0]
        raise DataConfigError(f"{source}: invalid YAML ({first})") from None
    if not isinstance(raw, dict):
        raise DataConfigError(f"{source}: expected a mapping with path/train/val/names")
    for key in ("train", "val", "names"):
        if raw.get(key) in (None, "", []):
            raise DataConfigError(f"{source}: missing key '{key}'")
    root = Path(str(raw.get("path") or ".")).expanduser()
    root = (root if root.is_absolute() else source.parent / root).resolve()
    if not root.is_dir():
        raise DataConfigError(f"{source}: dataset root 'path' not found: {root}")
    names = _parse_names(raw["names"], source)
    if "nc" in raw and int(raw["nc"]) != len(names):
        raise DataConfigError(f"{source}: nc={raw['nc']} but 'names' has {len(names)} entries")
    splits = {
        key: _resolve_sources(raw[key], root, key, source) if raw.get(key) else [] for key in SPLITS
    }
    return DataConfig(path=root, **splits, names=names, nc=len(names), source=source)


def list_images(sources: list[Path]) -> list[Path]:
    """Image files of folders (recursive) and ``.txt`` lists, sorted, duplicates removed.

    ``.txt`` lines are relative to the list's folder (``./images/x.jpg`` as Ultralytics writes).

    Raises:
        DataConfigError: When a source is neither a folder, a ``.txt`` list nor an image.
    """
    files: list[Path] = []
    for src in sources:
        if src.is_dir():
            files += folder_images(src)
        elif src.suffix == ".txt":
            for line in src.read_text().splitlines():
                line = line.strip()
                if line:
                    p = Path(line)
                    files.append(p if p.is_absolute() else (src.parent / p))
        elif is_image(src):
            files.append(src)
        else:
            raise DataConfigError(f"unsupported image source {src} (folder, .txt or .json)")
    return sorted({Path(os.path.abspath(p)) for p in files})


def image_to_label_path(image: Path) -> Path:
    """Ultralytics label path: the last ``/images/`` becomes ``/labels/``, suffix ``.txt``."""
    sa, sb = f"{os.sep}images{os.sep}", f"{os.sep}labels{os.sep}"
    s = str(image)
    if sa in s:
        s = sb.join(s.rsplit(sa, 1))
    return Path(s).with_suffix(".txt")


#: What a ``data: {synthetic: {...}}`` entry generates unless it says otherwise. ``segments: true``
#: (or ``task: segment``) writes segmentation labels (visible + amodal polygons, COCO json).
SYNTHETIC_SPEC = {
    "kind": "apple",
    "train": 200,
    "val": 50,
    "imgsz": 320,
    "seed": 0,
    "workers": 1,
    "segments": False,
}

#: Names an experiment's ``data`` may give instead of a path: the embedded default datasets
#: (train 400, val 100, 320², seed 0), as ``(kind, task)``.
DATA_NAMES = {
    "synthetic": ("apple", "detect"),
    "synthetic-seg": ("apple", "segment"),
    "synthetic-tomato": ("tomato", "detect"),
    "synthetic-tomato-seg": ("tomato", "segment"),
}


def _named(data: object) -> tuple[str, str] | None:
    """``(kind, task)`` of a default-dataset name; a path that exists wins over a name."""
    if isinstance(data, str) and data in DATA_NAMES and not Path(data).exists():
        return DATA_NAMES[data]
    return None


def _synthetic_spec(raw: object) -> dict:
    if not isinstance(raw, dict):
        raise DataConfigError(f"data.synthetic must be a mapping, got {raw!r}")
    unknown = sorted(set(raw) - set(SYNTHETIC_SPEC) - {"task"})
    if unknown:
        raise DataConfigError(
            f"data.synthetic: unknown key(s) {unknown}; expected {sorted(SYNTHETIC_SPEC)} or task"
        )
    s = {**SYNTHETIC_SPEC, **raw}
    task = s.pop("task", None)
    if task not in (None, "detect", "segment"):
        raise DataConfigError(f"data.synthetic.task must be 'detect' or 'segment', got {task!r}")
    if task is not None:
        s["segments"] = task == "segment"
    s["segments"] = bool(s["segments"])
    return s


def resolve_data(
    data: str | os.PathLike | dict | None, root: str | os.PathLike | None = None
) -> Path:
    """The data YAML an experiment's ``data`` value means — the one place this is decided.

    Args:
        data: ``None`` or ``"synthetic"`` (the embedded default dataset, generated once under
            ``$FRUITNET_HOME/datasets/orchard-apple-v1``), ``"synthetic-seg"`` (its segmentation
            variant, ``orchard-apple-seg-v1``), ``"synthetic-tomato"`` / ``"synthetic-tomato-seg"``
            (the tomato ones), a ``{"synthetic": {kind, train, val, imgsz, seed, segments}}``
            mapping (generated once under ``root``; ``task: segment`` = ``segments: true``) or a
            data YAML path. An existing file or folder of a name's spelling is taken as a path.
        root: Where synthetic mappings are generated (default ``$FRUITNET_HOME/datasets``).

    Returns:
        The absolute path of the data YAML.
    """
    if data is None:
        return ensure_default_dataset()
    named = _named(data)
    if named is not None:
        return ensure_default_dataset(kind=named[0], task=named[1])
    if isinstance(data, dict) and "synthetic" in data:
        s = _synthetic_spec(data["synthetic"])
        folder = Path(root) if root is not None else fruitnet_home() / "datasets"
        name = f"{s['kind']}-s{s['seed']}-{s['train']}x{s['val']}-{s['imgsz']}"
        folder = folder / (f"{name}-seg" if s["segments"] else name)
        if not (folder / "data.yaml").is_file():
            # workers 1 by default: in this process (a fork pool after torch's threads started
            # can hang)
            generate_dataset(folder, train=s["train"], val=s["val"], imgsz=s["imgsz"],
                             seed=s["seed"], kind=s["kind"], workers=s["workers"],
                             segments=s["segments"])  # fmt: skip
        return (folder / "data.yaml").resolve()
    if isinstance(data, dict):
        raise DataConfigError(f"data {data!r}: expected a data YAML path or {{synthetic: {{...}}}}")
    return Path(data).expanduser().resolve()


def data_names(data: str | os.PathLike | dict | None) -> list[str]:
    """Class names of an experiment's ``data`` value, without generating synthetic data."""
    if data is None:
        return list(CLASSES["apple"])
    named = _named(data)
    if named is not None:
        return list(CLASSES[named[0]])
    if isinstance(data, dict) and "synthetic" in data:
        return list(CLASSES[data["synthetic"].get("kind", SYNTHETIC_SPEC["kind"])])
    return list(load_data_config(data).names.values())
