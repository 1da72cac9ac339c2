"""``dancingbox export gltf``: any take -> glTF 2.0 (``.glb`` or ``.gltf``); the flags and
sources of ``export bvh`` (:mod:`rt.export_cmd`), the file of :mod:`rt.gltf`."""

from __future__ import annotations

import argparse

from rt import export_cmd


def add_arguments(p: argparse.ArgumentParser) -> None:
    export_cmd.add_arguments(p, fmt="gltf")


def run(args: argparse.Namespace) -> int:
    return export_cmd.run_export(args, "gltf")
