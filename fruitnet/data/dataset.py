"""The YOLO dataset: validated records in, letterboxed and augmented samples out.

Every sample's randomness comes from ``(seed, epoch, index)`` only, so the same seed gives the
same batches whatever the number of workers. The epoch lives in a shared-memory tensor, so
``set_epoch`` reaches persistent worker processes too.
"""

from __future__ import annotations

from multiprocessing.pool import ThreadPool

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from fruitnet.data.augment import build_transform, merge_augment, moves_boxes, reseed
from fruitnet.data.config import DataConfig
from fruitnet.data.formats import LabelRecord
from fruitnet.data.letterbox import letterbox, rect_batch_shapes
from fruitnet.data.masks import instance_masks, overlap_index_map
from fruitnet.data.mosaic import Sample, mosaic4
from fruitnet.data.scan import scan_data_split
from fruitnet.data.validate import ValidationReport


def _xywhn_to_xyxy(b: np.ndarray, w: int, h: int) -> np.ndarray:
    out = np.empty_like(b, dtype=np.float32)
    out[:, 0], out[:, 2] = (b[:, 0] - b[:, 2] / 2) * w, (b[:, 0] + b[:, 2] / 2) * w
    out[:, 1], out[:, 3] = (b[:, 1] - b[:, 3] / 2) * h, (b[:, 1] + b[:, 3] / 2) * h
    return out


def masks_to_boxes(masks: list[np.ndarray]) -> np.ndarray:
    """Tight pixel ``x1, y1, x2, y2`` (x2/y2 exclusive) of each mask; NaN rows for empty masks."""
    out = np.full((len(masks), 4), np.nan, np.float32)
    for i, m in enumerate(masks):
        x, y, w, h = cv2.boundingRect((m > 0).astype(np.uint8))
        if w and h:
            out[i] = (x, y, x + w, y + h)
    return out


def pack_bits(masks: list[np.ndarray]) -> list[np.ndarray]:
    """0/1 masks packed 8 to a uint8 plane (mask k is bit ``k % 8`` of plane ``k // 8``).

    Every geometric step of the pipeline moves mask pixels without mixing them (nearest
    neighbour, crops, flips, zero fill), so bit planes go through it unchanged and the warp
    runs once per 8 masks instead of once per mask.
    """
    planes = []
    for start in range(0, len(masks), 8):
        plane = np.zeros(masks[start].shape, np.uint8)
        for bit, m in enumerate(masks[start : start + 8]):
            x, y, w, h = cv2.boundingRect((m != 0).view(np.uint8))  # only the mask's window
            win = np.s_[y : y + h, x : x + w]
            plane[win] |= (m[win] != 0).view(np.uint8) << bit
        planes.append(plane)
    return planes


def unpack_bit(planes: list[np.ndarray], k: int) -> np.ndarray:
    """Mask ``k`` (0/1 uint8) of :func:`pack_bits` planes."""
    return (planes[k // 8] >> (k % 8)) & 1


class YoloDataset(Dataset):
    """Images and YOLO labels, validated, with Ultralytics-style augmentation.

    Each item is a dict: ``img`` uint8 ``[3, H, W]`` RGB, ``cls`` ``[n]`` float32, ``bboxes``
    ``[n, 4]`` float32 ``cx, cy, w, h`` normalised to the network input, ``im_file``, ``index``
    (into :attr:`labels`), ``ori_shape`` ``(h0, w0)``, ``ratio_pad`` ``((rh, rw), (pad_w,
    pad_h))``, ``masks`` and ``amodal_masks``. ``ratio_pad`` maps predictions back to original
    pixels for non-augmented (validation) samples.

    Masks (``use_masks``): ``[n, H/r, W/r]`` uint8 per instance (r = ``mask_ratio``; instances
    may overlap), or with ``overlap_mask`` one ``[H/r, W/r]`` index map (value ``j + 1`` =
    instance ``j``, smaller instances on top, :func:`~fruitnet.data.masks.overlap_index_map`).
    Amodal masks (``use_amodal``) are always per instance, ``[n, H/r, W/r]``; an instance without
    an amodal polygon gets its visible mask. Otherwise these keys are ``None``.

    Visible and amodal masks are rasterised from the polygons at the resized image size and
    travel through mosaic, letterbox and the albumentations pipeline together (one call, so one
    set of random parameters). After a geometric transform each box is the tight box of its
    visible mask, and an instance whose visible mask left the image is dropped with its amodal
    mask.

    Attributes:
        labels: The usable records (skipped images and dropped rows are in ``report``).
        names: Class id → name.
        report: The :class:`ValidationReport` of the scan.
    """

    def __init__(
        self,
        records: list[LabelRecord],
        names: dict[int, str],
        imgsz: int = 640,
        augment: dict | None = None,
        training: bool = False,
        rect: bool = False,
        stride: int = 32,
        use_masks: bool = False,
        mask_ratio: int = 4,
        report: ValidationReport | None = None,
        cache_images: bool = False,
        use_amodal: bool = False,
        overlap_mask: bool = False,
    ) -> None:
        self.labels = [self._drop_crowd(r) if training else r for r in records]
        self.names = dict(names)
        self.imgsz, self.training, self.rect, self.stride = imgsz, training, rect, stride
        # Amodal masks need the visible ones: they give the boxes after a geometric transform.
        self.use_masks, self.use_amodal = use_masks or use_amodal, use_amodal
        self.mask_ratio, self.overlap_mask = int(mask_ratio), overlap_mask
        self.report = report or ValidationReport()
        self.hyp = merge_augment(augment)
        self.augment = training
        if training:
            self.tf_mosaic = build_transform(self.hyp, imgsz, mosaic=True)
            self.tf_single = build_transform(self.hyp, imgsz, mosaic=False)
        # epoch, total_epochs, seed: shared memory so that worker processes see set_epoch.
        self._state = torch.tensor([0, 0, 0], dtype=torch.int64).share_memory_()
        self.batch_shapes: np.ndarray | None = None
        self._images: dict[str, tuple[np.ndarray, tuple[int, int]]] = {}
        if cache_images:
            self.cache_images()

    def cache_images(self, threads: int = 8) -> int:
        """Decode and resize every image once into RAM (Ultralytics ``cache=ram``).

        Filled in the main process before the loader forks, so workers share it copy-on-write.

        Returns:
            Bytes held.
        """
        with ThreadPool(threads) as pool:
            loaded = pool.map(self._read_resized, range(len(self)))
        self._images = {r.im_file: v for r, v in zip(self.labels, loaded)}
        return sum(img.nbytes for img, _ in loaded)

    @staticmethod
    def _drop_crowd(r: LabelRecord) -> LabelRecord:
        if not r.iscrowd.any():
            return r
        keep = ~r.iscrowd
        segs = [s for s, k in zip(r.segments, keep) if k] if r.segments else []
        amodal = [s for s, k in zip(r.amodal_segments, keep) if k] if r.amodal_segments else []
        return LabelRecord(
            r.im_file, r.shape, r.cls[keep], r.bboxes[keep], segs, r.iscrowd[keep], r.label_file,
            amodal_segments=amodal if any(amodal) else [],
        )  # fmt: skip

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def epoch(self) -> int:
        """Current epoch (0-based), as set by :meth:`set_epoch`."""
        return int(self._state[0])

    @property
    def seed(self) -> int:
        """Base seed of the augmentation randomness."""
        return int(self._state[2])

    def set_seed(self, seed: int) -> None:
        """Set the base seed (the loader does this from its ``seed``)."""
        self._state[2] = int(seed)

    def set_epoch(self, epoch: int, total_epochs: int = 0) -> None:
        """Set the epoch; mosaic is off for the last ``close_mosaic`` epochs of ``total_epochs``."""
        self._state[0], self._state[1] = int(epoch), int(total_epochs)

    @property
    def mosaic_active(self) -> bool:
        """Whether mosaic may be applied at the current epoch."""
        if not self.training or self.rect or self.hyp["mosaic"] <= 0:
            return False
        epoch, total = int(self._state[0]), int(self._state[1])
        return not (total and epoch >= total - int(self.hyp["close_mosaic"]))

    def set_rect_batches(self, batch_size: int) -> list[list[int]]:
        """Sort images by aspect ratio and give each batch one stride-multiple shape.

        Returns:
            The batches as lists of indices (into the re-ordered ``labels``).
        """
        shapes = np.array([r.shape for r in self.labels], np.float64).reshape(-1, 2)
        order, batch_shapes = rect_batch_shapes(shapes, batch_size, self.imgsz, self.stride)
        self.labels = [self.labels[i] for i in order]
        self.batch_shapes = batch_shapes
        n = len(self.labels)
        return [list(range(i, min(i + batch_size, n))) for i in range(0, n, batch_size)]

    def _read(self, index: int) -> np.ndarray:
        path = self.labels[index].im_file
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(
                f"image disappeared or became unreadable since the scan: {path}"
            )
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    @staticmethod
    def _masks(rec: LabelRecord, h: int, w: int, amodal: bool = False) -> list[np.ndarray]:
        """Per-instance uint8 masks at ``(h, w)`` (filled boxes for instances without polygons)."""
        return list(instance_masks(rec, (h, w), amodal).view(np.uint8))

    def _read_resized(self, index: int) -> tuple[np.ndarray, tuple[int, int]]:
        img = self._read(index)
        h0, w0 = img.shape[:2]
        r = self.imgsz / max(h0, w0)
        if r != 1:
            interp = cv2.INTER_LINEAR if (self.augment or r > 1) else cv2.INTER_AREA
            img = cv2.resize(img, (round(w0 * r), round(h0 * r)), interpolation=interp)
        return img, (h0, w0)

    def load_sample(self, index: int) -> tuple[Sample, tuple[int, int]]:
        """Read an image, resized so its long side is ``imgsz``, with pixel boxes and masks."""
        rec = self.labels[index]
        cached = self._images.get(rec.im_file)
        img, (h0, w0) = cached if cached is not None else self._read_resized(index)
        h, w = img.shape[:2]
        boxes = _xywhn_to_xyxy(rec.bboxes, w, h)
        masks = self._masks(rec, h, w) if self.use_masks else None
        amodal = self._masks(rec, h, w, amodal=True) if self.use_amodal else None
        return Sample(img, boxes, rec.cls.copy(), masks, amodal), (h0, w0)

    def _rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed & 0xFFFFFFFFFFFF, self.epoch, index])

    def _mosaic(self, index: int, rng: np.random.Generator) -> Sample:
        others = rng.integers(0, len(self), 3)
        samples = [self.load_sample(int(i))[0] for i in (index, *others)]
        s = self.imgsz
        center = (int(rng.uniform(s / 2, 1.5 * s)), int(rng.uniform(s / 2, 1.5 * s)))
        return mosaic4(samples, s, center)

    def __getitem__(self, index: int) -> dict:
        rng = self._rng(index)
        rec = self.labels[index]
        shape = (
            tuple(int(v) for v in self.batch_shapes[index])
            if self.batch_shapes is not None
            else (self.imgsz, self.imgsz)
        )
        if self.training and self.mosaic_active and rng.random() < self.hyp["mosaic"]:
            smp, transform = self._mosaic(index, rng), self.tf_mosaic
            ori_shape, ratio_pad = rec.shape, ((1.0, 1.0), (0.0, 0.0))
        else:
            smp, ori_shape = self.load_sample(index)
            h, w = smp.img.shape[:2]
            scale = min(1.0, shape[0] / h, shape[1] / w)  # no upscaling (Ultralytics scaleup=False)
            both = None if smp.masks is None else smp.masks + (smp.amodal or [])
            img, boxes, both, ((rh, rw), pad) = letterbox(
                smp.img, shape, smp.boxes, both, ratio=scale
            )
            # Fold load_sample's resize into the ratio: original pixels -> network pixels.
            ratio_pad = ((rh * h / ori_shape[0], rw * w / ori_shape[1]), pad)
            masks, amodal = self._split(both, len(smp.cls), smp.amodal is not None)
            smp = Sample(img, boxes, smp.cls, masks, amodal)
            transform = self.tf_single if self.training else None
        if transform is not None:
            smp = self._apply(transform, smp, rng)
        return self._to_item(smp, index, rec.im_file, ori_shape, ratio_pad)

    @staticmethod
    def _split(both: list | None, n: int, with_amodal: bool) -> tuple[list | None, list | None]:
        """Visible + amodal masks that travelled as one list, apart again."""
        if both is None:
            return None, None
        return both[:n], (both[n:] if with_amodal else None)

    def _apply(self, transform, smp: Sample, rng: np.random.Generator) -> Sample:
        reseed(transform, rng)
        if not moves_boxes(transform):  # photometric only: boxes and masks unchanged
            image = transform(image=smp.img)["image"]
            return Sample(image, smp.boxes, smp.cls, smp.masks, smp.amodal)
        h, w = smp.img.shape[:2]
        boxes = np.clip(smp.boxes, 0, [w, h, w, h])
        ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        idx = np.nonzero(ok)[0]
        kwargs = {"image": smp.img, "bboxes": boxes[ok], "idx": idx}
        if smp.masks is not None and len(idx):
            # One call, so visible and amodal masks get the same random parameters.
            amodal = [smp.amodal[i] for i in idx] if smp.amodal is not None else []
            kwargs["masks"] = pack_bits([smp.masks[i] for i in idx] + amodal)
        out = transform(**kwargs)
        kept = np.asarray(out["idx"], np.int64)
        boxes = np.asarray(out["bboxes"], np.float32).reshape(-1, 4)
        if smp.masks is None:
            return Sample(out["image"], boxes, smp.cls[kept])
        pos = {int(j): k for k, j in enumerate(idx)}
        rows = [pos[int(j)] for j in kept]
        planes = out.get("masks", [])
        masks = [unpack_bit(planes, k) for k in rows]
        amodal = None if smp.amodal is None else [unpack_bit(planes, len(idx) + k) for k in rows]
        if masks:  # masks give tight boxes after rotation/shear
            tight = masks_to_boxes(masks)
            good = ~np.isnan(tight[:, 0])
            boxes, kept = tight[good], kept[good]
            masks = [m for m, g in zip(masks, good) if g]
            if amodal is not None:
                amodal = [m for m, g in zip(amodal, good) if g]
        return Sample(out["image"], boxes, smp.cls[kept], masks, amodal)

    def _stack(self, masks: list[np.ndarray] | None, h: int, w: int) -> torch.Tensor:
        """``[n, h/r, w/r]`` uint8 of per-instance masks (nearest subsampling by r)."""
        r = self.mask_ratio
        stack = [m[r // 2 :: r, r // 2 :: r] for m in (masks or [])]
        return torch.from_numpy(
            np.stack(stack) if stack else np.zeros((0, h // r, w // r), np.uint8)
        )

    def _to_item(self, smp: Sample, index: int, im_file: str, ori_shape, ratio_pad) -> dict:
        h, w = smp.img.shape[:2]
        b = np.clip(smp.boxes.reshape(-1, 4), 0, [w, h, w, h])  # a label may overhang the edge
        xywh = np.stack(
            [
                (b[:, 0] + b[:, 2]) / 2 / w,
                (b[:, 1] + b[:, 3]) / 2 / h,
                (b[:, 2] - b[:, 0]) / w,
                (b[:, 3] - b[:, 1]) / h,
            ],
            axis=1,
        ).astype(np.float32)
        masks = amodal = None
        if self.use_masks:
            masks = self._stack(smp.masks, h, w)
            if self.overlap_mask:
                masks = torch.from_numpy(overlap_index_map(masks.numpy()))
        if self.use_amodal:
            amodal = self._stack(smp.amodal, h, w)
        return {
            "img": torch.from_numpy(np.ascontiguousarray(smp.img.transpose(2, 0, 1))),
            "cls": torch.from_numpy(smp.cls.astype(np.float32)),
            "bboxes": torch.from_numpy(xywh),
            "im_file": im_file,
            "index": int(index),
            "ori_shape": tuple(int(v) for v in ori_shape),
            "ratio_pad": ratio_pad,
            "masks": masks,
            "amodal_masks": amodal,
        }


def build_dataset(
    cfg: DataConfig,
    split: str = "train",
    imgsz: int = 640,
    augment: dict | None = None,
    training: bool | None = None,
    rect: bool = False,
    stride: int = 32,
    cache: bool = True,
    use_masks: bool = False,
    cache_images: bool = False,
    use_amodal: bool = False,
    overlap_mask: bool = False,
    mask_ratio: int = 4,
) -> YoloDataset:
    """Scan, validate and wrap one split of a data config.

    Args:
        cfg: From :func:`fruitnet.data.load_data_config`.
        split: ``train``, ``val`` or ``test``.
        imgsz: Network input size.
        augment: Overrides of :data:`DEFAULT_AUGMENT` (used when ``training``).
        training: Apply augmentation (default: ``split == "train"``).
        rect: Rectangular letterboxed batches (validation); set by the loader's batch size.
        stride: Model stride; rect shapes are multiples of it.
        cache: Use the label cache.
        use_masks: Also yield instance masks (from polygons, else filled boxes).
        use_amodal: Also yield amodal masks (``labels_amodal`` / COCO ``amodal_segmentation``;
            an instance without one gets its visible mask); implies ``use_masks``.
        overlap_mask: Visible masks as one index map per image (Ultralytics ``overlap_mask``).
        mask_ratio: Masks are yielded at ``1/mask_ratio`` of the network input.
        cache_images: Keep the decoded, resized images in RAM (worth it when JPEG decoding
            dominates, e.g. mosaic at 640: four decodes per sample).

    Returns:
        The dataset; its ``report`` lists every skipped image and dropped row.
    """
    records, report = scan_data_split(cfg, split, cache=cache)
    return YoloDataset(
        records,
        cfg.names,
        imgsz=imgsz,
        augment=augment,
        training=split == "train" if training is None else training,
        rect=rect,
        stride=stride,
        use_masks=use_masks,
        mask_ratio=mask_ratio,
        report=report,
        cache_images=cache_images,
        use_amodal=use_amodal,
        overlap_mask=overlap_mask,
    )
