"""dancingbox distill package: training data, training, consistency distillation, export.

Training data (issue #3): :mod:`distill.readers` (BVH / DeepMimic, folders or archives),
:mod:`distill.joint_maps` + :mod:`distill.retarget` (any rig -> canonical 22 joints),
:mod:`distill.resample`, :mod:`distill.normalize`, :mod:`distill.build` (the pipeline behind
``dancingbox data build``, :mod:`distill.data_build`), :mod:`distill.dataset` (the cached
format and :func:`distill.dataset.load_dataset`), :mod:`distill.proxy_boxes` (skeleton motion
-> 1-8 oriented boxes with augmentations) and :mod:`distill.render` (``dancingbox data show``,
:mod:`distill.data_show`).
"""
