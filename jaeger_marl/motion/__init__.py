"""Human motion to robot motion (JAEGER §3.1): sources, the IK teacher, the MLP retargeter.

- :mod:`.human`, :mod:`.skeleton`: the one internal format (global joint positions, canonical
  SMPL joint names) and the canonical skeleton;
- :mod:`.sources`: readers (joint ``.npz``, AMASS via smplx, BVH, OMOMO ``.pt``) and the embedded
  procedural generator; :mod:`.resample`, :mod:`.filters`: 50 Hz and curation;
- :mod:`.scaling` (stage 1: size/proportion fit), :mod:`.ik` (stage 2: batched keypoint IK on the
  differentiable FK of :mod:`.fk`), :mod:`.grounding` (foot contact);
- :mod:`.mlp`, :mod:`.train`, :mod:`.streaming`: the learned retargeter; :mod:`.direct_copy`: the
  HumanPlus-style baseline; :mod:`.retarget`: the whole pipeline into a ``MotionLibrary``.

Submodules load on first use, so ``import jaeger_marl.motion`` needs neither numpy nor torch.
"""

import importlib

__all__ = ["cli", "direct_copy", "features", "filters", "fk", "grounding", "human", "ik", "keypoints",
           "mlp", "poses", "resample", "retarget", "rotations", "scaling", "skeleton", "sources",
           "streaming", "train"]


def __getattr__(name):
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
