"""Transfer-function files: TOML ``[transfer]`` tables, ParaView JSON presets and CSV.

[`load_transfer`][dvr.io.transfers.load_transfer] chooses the reader by suffix:

- ``.toml`` — the ``[transfer]`` table of a scene or of a file written by
  [`save_transfer`][dvr.io.transfers.save_transfer] (knot lists, or control points with ``knots``);
- ``.json`` — a ParaView preset ([`dvr.io.presets.from_paraview`][dvr.io.presets.from_paraview]; colour and opacity
  per ``unit_distance``, baked to ``knots`` knots, x read over ``value_range`` when given);
- ``.csv`` — control points ([`dvr.io.presets.read_csv`][dvr.io.presets.read_csv]).

[`save_transfer`][dvr.io.transfers.save_transfer] writes TOML (``.toml``), a ParaView preset (``.json``) or CSV
(``.csv``, the lossless ``s,q_r,q_g,q_b,kappa`` layout), atomically.
"""

from __future__ import annotations

from pathlib import Path

import tomllib

from ..errors import bad
from ..model import TransferFunction
from .files import atomic_write_bytes
from .presets import from_paraview, read_csv, write_csv, write_paraview

__all__ = ["TRANSFER_SUFFIXES", "load_transfer", "save_transfer", "read_toml"]

TRANSFER_SUFFIXES = (".toml", ".json", ".csv")


def read_toml(func: str, path, param: str = "path") -> dict:
    """Parse a TOML file: ``FileNotFoundError`` when missing, ``ValueError`` naming the
    file when it is not UTF-8 text or not valid TOML."""
    p = Path(path)
    if not p.is_file():
        raise bad(func, param, str(path), "an existing TOML file", FileNotFoundError)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise bad(func, param, str(path), f"a UTF-8 text file (this one is binary: {e})") from None
    except tomllib.TOMLDecodeError as e:
        raise bad(func, param, str(path), f"a valid TOML file ({e})") from None


def load_transfer(path, *, knots: int = 64, value_range=None,
                  unit_distance: float | None = None) -> TransferFunction:
    """Read a transfer function from ``path`` (module docstring). ``knots``,
    ``value_range`` and ``unit_distance`` apply to ParaView presets and CSV files (the
    knot lists of a TOML file are used as they are)."""
    f = "load_transfer"
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in TRANSFER_SUFFIXES:
        raise bad(f, "path", str(path), "a file ending in " + ", ".join(TRANSFER_SUFFIXES))
    if not p.is_file():
        raise bad(f, "path", str(path), "an existing transfer-function file", FileNotFoundError)
    if suffix == ".json":
        return from_paraview(p, knots=knots, value_range=value_range, unit_distance=unit_distance)
    if suffix == ".csv":
        return read_csv(p, knots=knots, value_range=value_range,
                        unit_distance=1.0 if unit_distance is None else unit_distance)
    doc = read_toml(f, p)
    if "transfer" not in doc:
        raise bad(f, "path", str(path), "a TOML file with a [transfer] table")
    if not isinstance(doc["transfer"], dict):
        raise bad(f, "path", str(path),
                  f"a [transfer] *table* (here 'transfer' is of type {type(doc['transfer']).__name__})")
    return TransferFunction.from_dict(doc["transfer"])


def save_transfer(path, tf: TransferFunction, **options) -> None:
    """Write ``tf`` to ``path``, atomically: ``.toml`` (a ``[transfer]`` table, plus any
    extra tables given as ``options``, e.g. ``uncertainty={...}``), ``.json`` (ParaView
    preset; ``options`` go to [`dvr.io.presets.to_paraview`][dvr.io.presets.to_paraview]) or ``.csv``
    ([`dvr.io.presets.write_csv`][dvr.io.presets.write_csv])."""
    import tomli_w

    f = "save_transfer"
    if not isinstance(tf, TransferFunction):
        raise bad(f, "tf", tf, "a dvr.TransferFunction")
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        write_paraview(path, tf, **options)
    elif suffix == ".csv":
        write_csv(path, tf, **options)
    elif suffix == ".toml":
        doc = {"transfer": tf.to_dict()}
        for key, table in options.items():
            if key == "transfer" or not isinstance(table, dict):
                raise bad(f, key, table, "an extra TOML table (a dict) other than 'transfer'")
            doc[key] = table
        atomic_write_bytes(path, tomli_w.dumps(doc).encode())
    else:
        raise bad(f, "path", str(path), "a file ending in " + ", ".join(TRANSFER_SUFFIXES))
