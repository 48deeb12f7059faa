"""Human motion sources, each producing a :class:`~jaeger_marl.motion.human.HumanMotion`.

- ``joint_npz``: plain ``.npz`` joint positions (optionally with a name mapping);
- ``amass``: AMASS SMPL-H / SMPL-X parameter ``.npz`` through ``smplx`` and user model files;
- ``bvh``: BVH files (CMU, LAFAN1, ...);
- ``holosoma``: the real clips of the holosoma-retargeting wheel (OMOMO ``.pt``, climbing ``.npy``);
- ``procedural``: the embedded generator, no file needed.

:func:`load_motion` picks the reader from the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from ...npz import open_npz
from ..human import HumanMotion


def load_motion(path: str | Path, mapping: Mapping[str, str] | None = None, *,
                smpl_model_dir: str | Path | None = None, smpl_gender: str | None = None,
                bvh_scale: float | str = "cm", bvh_up_axis: str = "y") -> HumanMotion:
    """Read any supported file: ``.npz`` (joint positions or AMASS parameters), ``.bvh``, OMOMO
    ``.pt`` or climbing-mocap ``.npy``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"motion file not found: {path}")
    suffix = path.suffix.lower()
    if mapping is not None and suffix in (".pt", ".npy"):
        raise ValueError(f"{path}: a joint mapping applies to joint-position .npz and .bvh files; "
                         f"{suffix} clips come in their own fixed skeleton")
    if suffix == ".bvh":
        from .bvh import load_bvh

        return load_bvh(path, mapping, scale=bvh_scale, up_axis=bvh_up_axis)
    if suffix == ".pt":
        from .holosoma import load_omomo

        return load_omomo(path)
    if suffix == ".npy":
        from .holosoma import load_climb

        return load_climb(path)
    if suffix == ".npz":
        with open_npz(path, "motion file") as data:
            is_amass = "positions" not in data.files and "poses" in data.files
        if not is_amass:
            from .joint_npz import load_joint_npz

            return load_joint_npz(path, mapping)
        if mapping is not None:
            raise ValueError(f"{path}: is an AMASS parameter file, whose joints are SMPL's: a joint "
                             f"mapping does not apply")
        if smpl_model_dir is None:
            raise ValueError(f"{path}: is an AMASS parameter file; pass smpl_model_dir (the folder "
                             f"with smplh/ or smplx/ model files) to read it")
        from .amass import load_amass

        return load_amass(path, smpl_model_dir, gender=smpl_gender)
    raise ValueError(f"{path}: unsupported motion file type {suffix!r} (use .npz, .bvh, .pt or .npy)")
