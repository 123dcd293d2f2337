"""A procedural street world with an exact camera+IMU rig (``dynadepth synth``).

Modules: :mod:`.trajectory` (smooth KITTI-like vehicle motion, exact kinematics), :mod:`.rig`
(intrinsics and extrinsics, ``config/rig_synthetic.yaml``), :mod:`.world` (scene generation per
seed and style), :mod:`.textures` (procedural surface patterns), :mod:`.renderer` (vectorised
analytic ray casting in torch), :mod:`.degrade` (illumination change, black squares),
:mod:`.drive` (the bag writer loop), :mod:`.kitti_raw` (KITTI raw layout), :mod:`.preview`.
See ``docs/SYNTHETIC.md``.
"""
