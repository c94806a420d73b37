"""Argument types shared by the commands: checked at parse time, so a bad value is one line naming the flag."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mgt.io import IMAGE_SUFFIXES  # the formats write_image encodes


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def int_in(low: int, high: int):
    """An argparse type: an integer in [low, high] (every numeric option has an upper bound: a huge value is an error
    naming the flag, never a crash or an hour-long run)."""

    def parse(text: str) -> int:
        value = _int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low} and <= {high}, got {value}")
        return value

    parse.__name__ = f"integer {low}..{high}"
    return parse


def float_in(low: float, high: float, low_open: bool = False):
    """An argparse type: a finite number in [low, high] (or (low, high] with ``low_open``)."""

    def parse(text: str) -> float:
        value = _finite(text, low, strict=low_open)
        if value > high:
            raise argparse.ArgumentTypeError(f"expected a number {'>' if low_open else '>='} {low:g} and <= {high:g}, "
                                             f"got {text}")
        return value

    parse.__name__ = f"number {low:g}..{high:g}"
    return parse


# the bounds of the options shared by several commands
MAX_SEED = 2**31 - 1
seed_int = int_in(0, MAX_SEED)
threads_int = int_in(1, 256)  # interpreter / torch threads (a huge count crashes the runtime)
workers_int = int_in(1, 256)  # worker processes
count_int = int_in(1, 10_000_000)  # samples
person_index_int = int_in(0, 63)  # which person (the detector looks for at most 64)
iterations_int = int_in(1, 100_000)
batch_int = int_in(1, 1024)


def size_px(text: str) -> int:
    """An image side in pixels, 16 to 8192."""
    value = _int(text)
    if not 16 <= value <= 8192:
        raise argparse.ArgumentTypeError(f"expected a size of 16 to 8192 pixels, got {value}")
    return value


def _finite(text: str, low: float, strict: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < low or (strict and value == low):
        raise argparse.ArgumentTypeError(f"expected a finite number {'>' if strict else '>='} {low:g}, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    return _finite(text, 0.0, strict=True)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    return _finite(text, 0.0, strict=False)


def image_path(text: str) -> str:
    """An output image path whose suffix names a format OpenCV writes."""
    if Path(text).suffix.lower() not in IMAGE_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text!r}: the file name must end in one of {', '.join(IMAGE_SUFFIXES)}")
    return text


def output_folder(text: str) -> str:
    """An output folder: missing (created later) or an existing folder, never an existing file (on the path)."""
    path = Path(text)
    for part in (path, *path.parents):
        if part.exists():
            if not part.is_dir():
                what = "is" if part == path else f"lies inside {part}, which is"
                raise argparse.ArgumentTypeError(f"{text!r} {what} a file, not a folder")
            break
    return text


def weights_path(text: str) -> str:
    """An output ``.pt`` file."""
    if Path(text).suffix.lower() != ".pt":
        raise argparse.ArgumentTypeError(f"{text!r}: the weights file name must end in .pt")
    return text


def phenotype_setting(text: str) -> tuple[str, float]:
    """``NAME=VALUE``: a phenotype value in [0, 1] (Anny: gender 0 male .. 1 female, age, muscle, weight, height,
    proportions), or ``age=YEARS y`` (e.g. ``age=8y``: Anny's age calibration). Names are checked against the body
    model when it is loaded."""
    name, sep, value = text.partition("=")
    name, value = name.strip().lower(), value.strip().lower()
    if not sep or not name or not value:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. age=0.3, age=8y, gender=0), got {text!r}")
    if value.endswith("y"):
        if name != "age":
            raise argparse.ArgumentTypeError(f"{text!r}: only age takes years (e.g. age=8y)")
        years = _finite(value[:-1].strip(), 0.0, strict=False)
        if not 1.0 <= years <= 110.0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an age of 1 to 110 years")
        from mgt.data.phenotypes import age_value

        return name, float(age_value(years))
    number = _finite(value, 0.0, strict=False)
    if number > 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: phenotype values lie in [0, 1]" +
                                         (" (or give years: age=8y)" if name == "age" else ""))
    return name, number


def phenotype_vector(settings, labels, base=None):
    """``mgt.body.labels.phenotype_vector`` (the library's) with errors in the CLI's words (``--phenotype``)."""
    from mgt.body.labels import phenotype_vector as vector

    try:
        return vector(settings, labels, base)
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None

