"""The models shipped in the package, ``pretrained:NAME``, and model specs (a path or ``pretrained:NAME``).

The shipped models are package data in ``training/pretrained/``: ``NAME.zip``
(the SB3 model) and ``NAME.json`` (its training record, with the scores it was
measured with). :func:`model_path` and :func:`model_record` take either kind of
spec, as ``--policy`` and ``--init`` do.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .records import config_from_dict, read_record_file, read_training_record

if TYPE_CHECKING:
    from cascade_env.core.config import CascadeFormationConfig

__all__ = ["PRETRAINED_DIR", "PRETRAINED_PREFIX", "pretrained_names", "pretrained_files", "model_path",
           "model_record", "model_config", "load_pretrained"]

#: Where the shipped models are: ``NAME.zip`` (the SB3 model) and ``NAME.json`` (its training record,
#: with the scores it was measured with), package data of ``training``.
PRETRAINED_DIR = Path(__file__).with_name("pretrained")
PRETRAINED_PREFIX = "pretrained:"


def pretrained_names() -> list[str]:
    """The names of the models shipped in the package (``pretrained:NAME``), sorted."""
    folder = PRETRAINED_DIR
    return sorted(p.stem for p in folder.glob("*.zip")) if folder.is_dir() else []


def pretrained_files(name: str) -> tuple[Path, Path]:
    """The shipped model ``name``'s ``NAME.zip`` and ``NAME.json``; ValueError listing the names for another."""
    names = pretrained_names()
    if not isinstance(name, str) or name not in names:
        shipped = f"the shipped ones are {names}" if names else "none is shipped in this installation"
        raise ValueError(f"no pretrained model {name!r} ({PRETRAINED_PREFIX}NAME): {shipped}")
    return PRETRAINED_DIR / f"{name}.zip", PRETRAINED_DIR / f"{name}.json"


def model_path(spec: str | Path) -> Path:
    """The file of a model spec: ``pretrained:NAME`` (:func:`pretrained_files`) or a path (``.zip`` optional)."""
    if isinstance(spec, str) and spec.startswith(PRETRAINED_PREFIX):
        return pretrained_files(spec[len(PRETRAINED_PREFIX):])[0]
    path = Path(spec)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    return path


def model_record(spec: str | Path) -> tuple[dict[str, Any], str] | None:
    """The training record of a model spec and where it was read: :func:`~training.records.read_training_record`'s.

    For ``pretrained:NAME`` the shipped ``NAME.json`` (the record, with the
    scores it was measured with), else the record inside ``NAME.zip``.
    """
    if isinstance(spec, str) and spec.startswith(PRETRAINED_PREFIX):
        archive, record = pretrained_files(spec[len(PRETRAINED_PREFIX):])
        if record.is_file():
            return read_record_file(record), str(record)
        return read_training_record(archive)
    return read_training_record(spec)


def model_config(spec: str | Path, flag: str = "--policy") -> CascadeFormationConfig:
    """The env config a model spec's training record holds (the config it was trained on and acts with).

    ``ValueError`` naming ``flag`` and ``spec`` where there is no model, or it has no record.
    """
    if not model_path(spec).is_file():
        raise ValueError(f"{flag} {str(spec)!r}: no model there (a .zip of cascade-formation train, or "
                         f"pretrained:NAME with NAME one of {pretrained_names()})")
    found = model_record(spec)
    if found is None:
        raise ValueError(f"{flag} {str(spec)!r}: the model has no training record (its config and observations)")
    return config_from_dict(found[0]["config"], f"{found[1]}: ")


def load_pretrained(name: str, venv=None):
    """The shipped model ``name`` (``pretrained:NAME``) as an SB3 ``PPO``, on the CPU."""
    from .sb3_models import load_model

    return load_model(pretrained_files(name)[0], venv)
