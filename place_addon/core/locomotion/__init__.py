"""Locomotion synthesis of paper §5: deformable clips, path following, inverse-blended transition,
precise arrival, short-range stepping and leg IK.  See :mod:`.synthesis` for the stage contract."""
