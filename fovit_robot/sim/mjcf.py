"""Writing MJCF: ``sub`` appends one element to an ``xml.etree.ElementTree`` tree; ``to_xml``.

Why ElementTree and not ``dm_control.mjcf`` (which the robot extra installs): the MJCF text is an
artefact of its own here. ``AlohaEnv.mjcf`` hands it to ``pytorch_kinematics``, tests and datasets
rely on it compiling to the same model bit for bit, and ``WORKCELL_VERSION`` tags datasets by it.
This writer controls every character: numbers are written with 6 significant digits (``0.3``,
not ``0.30000000000000004``), attributes in the order given, no generated names or classes.
``dm_control.mjcf`` writes full-precision floats, names every unnamed element
(``//unnamed_geom_0``) and adds ``class="/"`` to each, so the compiled model would differ in its
last bits and in its names (and every recorded dataset would need a new workcell version); it
also costs about 0.4 s and lxml / absl at import, and warns about a missing display on headless
machines. Its schema checks are covered by MuJoCo's compiler, which every test runs.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

__all__ = ["format_value", "sub", "to_xml"]


def format_value(value: Any) -> str:
    """An attribute value as MJCF text: bools ``true``/``false``, floats with 6 significant
    digits (``-0`` as ``0``), sequences space-separated, anything else ``str``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:.6g}"
        return "0" if text == "-0" else text
    if isinstance(value, (tuple, list)):
        return " ".join(format_value(v) for v in value)
    return str(value)


def sub(parent: ET.Element, tag: str, **attrs: Any) -> ET.Element:
    """Append an MJCF element; keyword ``class_`` becomes ``class``, ``None`` values are dropped."""
    element = ET.SubElement(parent, tag)
    for key, value in attrs.items():
        if value is not None:
            element.set(key.rstrip("_"), format_value(value))
    return element


def to_xml(root: ET.Element) -> str:
    """The document under ``root`` as indented MJCF text."""
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
