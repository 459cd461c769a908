"""
Image datasets for deep clustering: scikit-learn's bundled digits (offline default) and MNIST from IDX files.

Every loader returns an :class:`ImageDataset`: float32 images of shape (N, 1, H, W) scaled to [0, 1] and, when known,
integer labels. Nothing here downloads anything; MNIST is read from a directory the user gives.
"""

from __future__ import annotations

import gzip
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATASET_NAMES = ("digits", "mnist", "file")

# The IDX type codes of the MNIST file format (http://yann.lecun.com/exdb/mnist/) and the big-endian dtypes they map to.
_IDX_DTYPES: dict[int, np.dtype] = {
    0x08: np.dtype(np.uint8),
    0x09: np.dtype(np.int8),
    0x0B: np.dtype(">i2"),
    0x0C: np.dtype(">i4"),
    0x0D: np.dtype(">f4"),
    0x0E: np.dtype(">f8"),
}

MNIST_FILES = {
    "train": ("train-images-idx3-ubyte", "train-labels-idx1-ubyte"),
    "test": ("t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte"),
}


@dataclass(frozen=True)
class ImageDataset:
    """
    A set of single-channel images with optional labels.

    :param images: (N, 1, H, W) float32 in [0, 1]
    :param labels: (N,) int64 class labels, or ``None`` for unlabelled data
    :param name: short name used in reports and file names
    """

    images: np.ndarray
    labels: np.ndarray | None = None
    name: str = "images"

    def __post_init__(self) -> None:
        images = check_images(self.images)
        object.__setattr__(self, "images", images)
        if self.labels is not None:
            labels = np.asarray(self.labels)
            if labels.ndim != 1 or labels.shape[0] != images.shape[0]:
                raise ValueError(f"labels must have shape ({images.shape[0]},) to match the images, got {labels.shape}")
            if labels.dtype.kind not in "iu":
                if labels.dtype.kind == "f" and np.all(np.isfinite(labels)) and np.all(labels == np.round(labels)):
                    labels = labels.astype(np.int64)
                else:
                    raise ValueError(f"labels must be integers, got dtype {labels.dtype}")
            object.__setattr__(self, "labels", labels.astype(np.int64, copy=False))

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """(channels, height, width) of one image."""
        return tuple(self.images.shape[1:])  # type: ignore[return-value]

    @property
    def n_classes(self) -> int | None:
        """Number of distinct labels, or ``None`` when unlabelled."""
        return None if self.labels is None else int(np.unique(self.labels).size)

    def subset(self, mask_or_index: np.ndarray, name: str | None = None) -> ImageDataset:
        """
        :param mask_or_index: boolean mask of length N or integer indices
        :param name: name of the subset (defaults to this dataset's name)
        :return: the selected images (and labels)
        """
        labels = None if self.labels is None else self.labels[mask_or_index]
        return ImageDataset(self.images[mask_or_index], labels, name or self.name)

    def with_classes(self, classes: list[int] | tuple[int, ...] | np.ndarray) -> ImageDataset:
        """
        :param classes: labels to keep
        :return: the images whose label is in ``classes``
        """
        if self.labels is None:
            raise ValueError("Cannot select classes of an unlabelled dataset (labels is None)")
        return self.subset(np.isin(self.labels, np.asarray(classes)))

    def train_test_split(self, test_fraction: float, seed: int | None = None) -> tuple[ImageDataset, ImageDataset]:
        """
        Random split, stratified by label when labels exist.

        :param test_fraction: share of the points in the test part, in (0, 1)
        :param seed: seed of the permutation
        :return: ``(train, test)``
        """
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
        rng = np.random.default_rng(seed)
        n = len(self)
        if self.labels is None:
            perm = rng.permutation(n)
            n_test = max(1, round(test_fraction * n))
            test_idx = perm[:n_test]
        else:
            test_parts = []
            for label in np.unique(self.labels):
                idx = rng.permutation(np.flatnonzero(self.labels == label))
                test_parts.append(idx[: round(test_fraction * idx.size)])
            test_idx = np.concatenate(test_parts)
        test_mask = np.zeros(n, dtype=bool)
        test_mask[test_idx] = True
        if test_mask.all() or not test_mask.any():
            raise ValueError(f"test_fraction={test_fraction} leaves an empty train or test part for {n} images")
        return self.subset(~test_mask, f"{self.name}-train"), self.subset(test_mask, f"{self.name}-test")


def check_images(images: np.ndarray, expected_shape: tuple[int, ...] | None = None, unit_range: bool = True) -> np.ndarray:
    """
    Validate a batch of images and bring it to (N, 1, H, W) float32.

    Accepted layouts: (N, H, W) or (N, 1, H, W). Values must be finite and, with ``unit_range``, in [0, 1] (scale raw
    pixels first).

    :param images: the images
    :param expected_shape: (1, H, W) the images must have (e.g. the shape a model was trained on)
    :param unit_range: whether the values must lie in [0, 1]
    :return: (N, 1, H, W) float32 array
    """
    if isinstance(images, ImageDataset):
        images = images.images
    arr = np.asarray(images)
    if arr.dtype.kind not in "fiub":
        raise TypeError(f"images must be a numeric array, got dtype {arr.dtype}")
    if arr.ndim == 3:
        arr = arr[:, None]
    if arr.ndim != 4 or arr.shape[1] != 1:
        raise ValueError(
            f"images must have shape (N, H, W) or (N, 1, H, W) (single channel), got {arr.shape}; "
            "flat vectors are rows of a 2-D array (n_samples, H * W)"
        )
    if arr.shape[0] == 0:
        raise ValueError("The dataset is empty: got 0 images")
    if min(arr.shape[2:]) < 1:
        raise ValueError(f"images must have at least one pixel, got {arr.shape[2]}x{arr.shape[3]}")
    arr = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError("images contain NaN or infinite values")
    if unit_range:
        check_unit_range(arr)
    if expected_shape is not None and tuple(arr.shape[1:]) != tuple(expected_shape):
        raise ValueError(f"images have shape {tuple(arr.shape[1:])} per image, the model expects {tuple(expected_shape)}")
    return arr


def check_unit_range(arr: np.ndarray, what: str = "image values") -> None:
    """
    :param arr: finite values
    :param what: what they are, for the message
    :raises ValueError: when a value lies outside [0, 1], with the divisor that fixes the common cases
    """
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        raise ValueError(
            f"{what} must lie in [0, 1], got range [{lo:g}, {hi:g}]; divide raw pixels by their maximum "
            "(16 for sklearn digits, 255 for MNIST)"
        )


def load_digits_dataset() -> ImageDataset:
    """
    scikit-learn's bundled hand-written digits: 1,797 images of 8x8 pixels, 10 classes, no download.

    :return: the dataset, pixels scaled from 0..16 to [0, 1]
    """
    from sklearn.datasets import load_digits

    bunch = load_digits()
    images = (bunch.images / 16.0).astype(np.float32)
    return ImageDataset(images, bunch.target.astype(np.int64), "digits")


def read_idx(path: str | os.PathLike) -> np.ndarray:
    """
    Read one IDX file (the MNIST format), raw or gzip-compressed (detected from the file's magic bytes).

    :param path: the file
    :return: the array with the shape and dtype the header declares (native byte order)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"IDX file not found: {path}")
    with open(path, "rb") as fh:
        raw = fh.read()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    if len(raw) < 4 or raw[0] != 0 or raw[1] != 0:
        raise ValueError(f"{path} is not an IDX file: its magic number must start with two zero bytes")
    type_code, n_dims = raw[2], raw[3]
    if type_code not in _IDX_DTYPES:
        raise ValueError(f"{path}: unknown IDX type code 0x{type_code:02x}; valid codes: {sorted(map(hex, _IDX_DTYPES))}")
    header_end = 4 + 4 * n_dims
    if len(raw) < header_end:
        raise ValueError(f"{path}: truncated IDX header ({n_dims} dimensions declared)")
    shape = struct.unpack(f">{n_dims}I", raw[4:header_end])
    dtype = _IDX_DTYPES[type_code]
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    payload = raw[header_end:]
    if len(payload) != expected:
        raise ValueError(f"{path}: the header declares shape {shape} ({expected} bytes) but the file holds {len(payload)}")
    return np.frombuffer(payload, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))


def write_idx(path: str | os.PathLike, array: np.ndarray, compress: bool | None = None) -> None:
    """
    Write an array as an IDX file (the inverse of :func:`read_idx`); used to make MNIST-format test files.

    :param path: output file
    :param array: uint8, int8, int16, int32, float32 or float64 array
    :param compress: gzip the file; by default when the name ends in ``.gz``
    """
    array = np.asarray(array)
    codes = {np.dtype(v).newbyteorder("=").str: k for k, v in _IDX_DTYPES.items()}
    key = array.dtype.newbyteorder("=").str
    if key not in codes:
        raise TypeError(f"IDX cannot store dtype {array.dtype}; use uint8, int8, int16, int32, float32 or float64")
    code = codes[key]
    header = bytes([0, 0, code, array.ndim]) + struct.pack(f">{array.ndim}I", *array.shape)
    data = header + array.astype(_IDX_DTYPES[code], copy=False).tobytes()
    path = Path(path)
    if compress is None:
        compress = path.suffix == ".gz"
    path.write_bytes(gzip.compress(data) if compress else data)


def _find_idx(directory: Path, stem: str) -> Path:
    # Both the original names and the common "." variant (train-images.idx3-ubyte), raw or gzipped.
    candidates = [stem, stem.replace("-idx", ".idx")]
    for name in candidates:
        for suffix in ("", ".gz"):
            path = directory / f"{name}{suffix}"
            if path.is_file():
                return path
    raise FileNotFoundError(
        f"No MNIST file {stem}[.gz] in {directory}; expected the standard IDX files "
        f"{', '.join(f for pair in MNIST_FILES.values() for f in pair)} (raw or .gz)"
    )


def load_mnist(directory: str | os.PathLike, split: str = "train") -> ImageDataset:
    """
    MNIST (or any dataset stored in the same IDX layout, e.g. Fashion-MNIST) from a local directory.

    :param directory: folder holding ``train-images-idx3-ubyte[.gz]``, ``train-labels-idx1-ubyte[.gz]``,
        ``t10k-images-idx3-ubyte[.gz]`` and ``t10k-labels-idx1-ubyte[.gz]``
    :param split: ``"train"`` or ``"test"``
    :return: the images scaled to [0, 1] with their labels
    """
    if split not in MNIST_FILES:
        raise ValueError(f"split must be one of {tuple(MNIST_FILES)}, got {split!r}")
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"MNIST directory not found: {directory}")
    image_stem, label_stem = MNIST_FILES[split]
    images = read_idx(_find_idx(directory, image_stem))
    labels = read_idx(_find_idx(directory, label_stem))
    if images.ndim != 3:
        raise ValueError(f"MNIST image file must hold a (N, H, W) array, got shape {images.shape}")
    if labels.ndim != 1 or labels.shape[0] != images.shape[0]:
        raise ValueError(f"MNIST label file must hold ({images.shape[0]},) labels, got shape {labels.shape}")
    scale = 255.0 if images.dtype == np.uint8 else max(float(images.max()), 1.0)
    return ImageDataset((images / scale).astype(np.float32), labels.astype(np.int64), f"mnist-{split}")


def load_array_file(path: str | os.PathLike) -> ImageDataset:
    """
    The user's own images from a ``.npy`` file (the images) or a ``.npz`` file (``images`` and optional ``labels``).

    Images are (N, H, W) or (N, 1, H, W); integer pixels are read as 0..255 and divided by 255, float pixels must
    already lie in [0, 1].

    :param path: the file
    :return: the dataset (``labels`` is ``None`` when the file has none)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Image file not found: {path}")
    labels = None
    if path.suffix == ".npz":
        with np.load(path) as archive:
            if "images" not in archive:
                raise ValueError(f"{path} has no 'images' array; its arrays: {sorted(archive.files)}")
            images = archive["images"]
            labels = archive["labels"] if "labels" in archive else None
    elif path.suffix == ".npy":
        images = np.load(path)
    else:
        raise ValueError(f"Unsupported image file {path.name}: use .npy (images) or .npz (images, labels)")
    if images.dtype.kind in "iu":
        images = images / 255.0
    return ImageDataset(images, labels, path.stem)


def load_dataset(name: str, data_dir: str | os.PathLike | None = None, split: str = "train") -> ImageDataset:
    """
    Load a dataset by name.

    :param name: ``"digits"`` (bundled with scikit-learn), ``"mnist"`` (IDX files in ``data_dir``) or ``"file"``
        (a .npy/.npz file given as ``data_dir``, see :func:`load_array_file`)
    :param data_dir: directory of the MNIST IDX files, or the image file
    :param split: MNIST split, ``"train"`` or ``"test"`` (digits and files have a single split)
    :return: the dataset
    """
    if name == "digits":
        return load_digits_dataset()
    if name == "mnist":
        if data_dir is None:
            raise ValueError("The mnist dataset is read from local IDX files: pass data_dir (CLI: --data-dir DIR)")
        return load_mnist(data_dir, split)
    if name == "file":
        if data_dir is None:
            raise ValueError("The file dataset needs the path of a .npy/.npz file (CLI: --data-dir FILE)")
        return load_array_file(data_dir)
    raise ValueError(f"Unknown dataset {name!r}; choose one of {DATASET_NAMES}")
