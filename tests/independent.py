"""Independent readers and kinematics, written here from the spec, to check the library against.

``parse_asf_amcparser_style`` / ``parse_amc_amcparser_style`` read files the way AMCParser-style
code does (CalciferZh/AMCParser and its many copies): fixed key order in bone blocks, limits
parsed by stripping one parenthesis from each token (so ``limits (-160.0 20.0)`` must have no
inner spaces), frames split on numeric lines. ``fk_spec`` is the CMU viewer convention written
per frame, per bone, with elementary rotations built here.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np


def _lines(path: Path) -> list[str]:
    raw = Path(path).read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    return raw.decode("ascii").splitlines()


def parse_asf_amcparser_style(path) -> dict:
    content = _lines(path)
    root = {"order": None, "axis": None}
    for n, line in enumerate(content):
        tokens = line.split()
        if tokens[:1] == ["order"]:
            root["order"] = tokens[1:]
        if tokens[:1] == ["axis"] and root["axis"] is None:
            root["axis"] = tokens[1]
        if line.strip() == ":bonedata":
            content = content[n + 1 :]
            break
    bones: dict[str, dict] = {}
    idx = 0

    def read_line():
        nonlocal idx
        line = content[idx].split()
        idx += 1
        return line

    while True:
        line = read_line()
        if line[0] == ":hierarchy":
            break
        assert line[0] == "begin", line
        line = read_line()
        assert line[0] == "id", line
        line = read_line()
        assert line[0] == "name", line
        name = line[1]
        line = read_line()
        assert line[0] == "direction", line
        direction = np.array([float(v) for v in line[1:]])
        line = read_line()
        assert line[0] == "length", line
        length = float(line[1])
        line = read_line()
        assert line[0] == "axis", line
        axis = np.array([float(v) for v in line[1:-1]])
        axis_order = line[-1]
        dof, limits = [], []
        line = read_line()
        if line[0] == "dof":
            dof = line[1:]
            for i in range(len(dof)):
                line = read_line()
                if i == 0:
                    assert line[0] == "limits", line
                    line = line[1:]
                assert len(line) == 2, line
                limits.append((float(line[0][1:]), float(line[1][:-1])))
            line = read_line()
        assert line[0] == "end", line
        bones[name] = dict(direction=direction, length=length, axis=axis, axis_order=axis_order, dof=dof, limits=limits)
    parents = {}
    line = read_line()
    assert line[0] == "begin"
    while True:
        line = read_line()
        if line[0] == "end":
            break
        for child in line[1:]:
            parents[child] = line[0]
    return {"root": root, "bones": bones, "parents": parents}


def parse_amc_amcparser_style(path) -> list[dict[str, list[float]]]:
    content = _lines(path)
    for n, line in enumerate(content):
        if line.strip() in (":DEGREES", ":RADIANS"):
            content = content[n + 1 :]
            break
    frames: list[dict[str, list[float]]] = []
    for line in content:
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0].isnumeric():
            frames.append({})
        else:
            frames[-1][tokens[0]] = [float(v) for v in tokens[1:]]
    return frames


def _r(axis: str, degrees: float) -> np.ndarray:
    t = np.radians(degrees)
    c, s = np.cos(t), np.sin(t)
    if axis in "xX":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis in "yY":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _axis_matrix(angles, order: str) -> np.ndarray:
    m = np.eye(3)
    for axis, angle in zip(order, angles, strict=True):
        m = _r(axis, angle) @ m
    return m


def fk_spec(asf: dict, frame: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """Bone end points in file units for one AMC frame (degrees): R = R_parent C M C^-1."""
    root_values = dict(zip(asf["root"]["order"], frame["root"], strict=True))
    order = asf["root"]["axis"]
    m_root = _axis_matrix([root_values[f"R{a}"] for a in order], order)
    rotation = {"root": m_root}
    position = {"root": np.array([root_values["TX"], root_values["TY"], root_values["TZ"]])}
    pending = list(asf["bones"])
    while pending:
        for name in list(pending):
            parent = asf["parents"][name]
            if parent not in rotation:
                continue
            bone = asf["bones"][name]
            c = _axis_matrix(bone["axis"], bone["axis_order"])
            m = np.eye(3)
            for dof, value in zip(bone["dof"], frame.get(name, []), strict=True):
                m = _r(dof[1], value) @ m
            rotation[name] = rotation[parent] @ c @ m @ c.T
            position[name] = position[parent] + rotation[name] @ (bone["length"] * bone["direction"])
            pending.remove(name)
    return position
