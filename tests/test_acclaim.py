"""acclaim: the ASF/AMC format on every shared CMU file, the spec's variants, quirks and errors."""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import data_root
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from independent import parse_amc_amcparser_style, parse_asf_amcparser_style

from videomocap import acclaim
from videomocap.errors import FormatError
from videomocap.skeleton import Motion, Skeleton

CMU = data_root() / "cmu"
ASF_FILES = sorted(CMU.glob("*/*.asf.gz"))
AMC_FILES = sorted(CMU.glob("*/*.amc.gz"))
needs_cmu = pytest.mark.skipif(not CMU.exists() and os.environ.get("CI") != "true", reason=f"no CMU data at {CMU}")


def amc_equal(a: acclaim.Amc, b: acclaim.Amc) -> bool:
    return (
        a.bones == b.bones
        and np.array_equal(a.frames, b.frames)
        and all(np.array_equal(a.values[k], b.values[k]) for k in a.bones)
        and a.degrees == b.degrees
        and a.fully_specified == b.fully_specified
        and a.comments == b.comments
    )


def text_of(path: Path) -> str:
    return gzip.decompress(path.read_bytes()).decode("ascii")


@needs_cmu
def test_the_shared_data_is_all_there(cmu_dir):
    assert len(ASF_FILES) == 17 and len(AMC_FILES) == 208


@needs_cmu
@pytest.mark.parametrize("path", ASF_FILES, ids=lambda p: p.name)
def test_every_cmu_asf_round_trips_exactly_and_reads_amcparser_style(path, tmp_path, cmu_dir):
    asf = acclaim.read_asf(path)
    assert len(asf.bones) == 30 and asf.root.order == ("TX", "TY", "TZ", "RX", "RY", "RZ")
    out = tmp_path / "out.asf"
    acclaim.write_asf(out, asf)
    assert acclaim.read_asf(out) == asf
    acclaim.write_asf(tmp_path / "again.asf", acclaim.read_asf(out))
    assert (tmp_path / "again.asf").read_bytes() == out.read_bytes()  # deterministic
    text = out.read_text()
    assert "limits (-160.0 20.0)" in text and "order TX TY TZ RX RY RZ" in text and "XYZ" in text
    independent = parse_asf_amcparser_style(out)
    for bone in asf.bones:
        other = independent["bones"][bone.name]
        np.testing.assert_array_equal(other["direction"], bone.direction)
        assert other["length"] == bone.length and other["dof"] == list(bone.dof)
        assert other["limits"] == list(bone.limits)


@needs_cmu
@pytest.mark.parametrize("path", AMC_FILES, ids=lambda p: p.name)
def test_every_cmu_amc_round_trips_exactly(path, tmp_path, cmu_dir):
    amc = acclaim.read_amc(path)
    manifest_frames = MANIFEST[path.relative_to(CMU).as_posix()]
    assert amc.n_frames == manifest_frames
    out = tmp_path / "out.amc"
    acclaim.write_amc(out, amc)
    again = acclaim.read_amc(out)
    assert amc_equal(amc, again)
    assert ":FULLY-SPECIFIED" in out.read_text()[:300]


def _manifest() -> dict[str, int]:
    path = CMU / "manifest.tsv"
    if not path.exists():
        return {}
    rows = [line.split("\t") for line in path.read_text().splitlines()[1:]]
    return {row[0]: int(row[3]) for row in rows if row[3]}


MANIFEST = _manifest()


@needs_cmu
def test_written_amc_reads_in_an_amcparser_style_reader(tmp_path, cmu_dir):
    amc = acclaim.read_amc(CMU / "07" / "07_01.amc.gz")
    acclaim.write_amc(tmp_path / "x.amc", amc)
    frames = parse_amc_amcparser_style(tmp_path / "x.amc")
    assert len(frames) == amc.n_frames
    for t in (0, 100, amc.n_frames - 1):
        for bone in amc.bones:
            assert frames[t][bone] == list(amc.values[bone][t])


@needs_cmu
def test_real_world_quirks_of_the_cmu_files(cmu_dir):
    raw = {p: gzip.decompress(p.read_bytes()) for p in [*ASF_FILES[:6], *AMC_FILES[:40]]}
    crlf = [p for p, b in raw.items() if b"\r\n" in b]
    assert crlf, "expected CRLF originals among the CMU files"
    for path in crlf:
        (acclaim.read_asf if path.name.endswith(".asf.gz") else acclaim.read_amc)(path)
    # Leading all-zero frames are values like any other.
    amc = acclaim.read_amc(CMU / "01" / "01_01.amc.gz")
    assert amc.frames[0] == 1 and np.all(np.diff(amc.frames) == 1)


@needs_cmu
def test_line_endings_final_newline_and_comments_do_not_change_values(tmp_path, cmu_dir):
    source = CMU / "07" / "07_01.amc.gz"
    reference = acclaim.read_amc(source)
    lines = text_of(source).splitlines()
    header = [line for line in lines if line.startswith("#")]
    variants = {
        "crlf.amc": "\r\n".join(lines) + "\r\n",
        "nofinal.amc": "\n".join(lines),
        "comments.amc": "\n".join(lines[:10] + ["# a comment between frames", "   "] + lines[10:]),
        "cr.amc": "\r".join(lines),
    }
    for name, text in variants.items():
        (tmp_path / name).write_bytes(text.encode("ascii"))
        got = acclaim.read_amc(tmp_path / name)
        assert got.comments == tuple(header)
        assert all(np.array_equal(got.values[b], reference.values[b]) for b in reference.bones), name
    asf_text = text_of(CMU / "07" / "07.asf.gz")
    (tmp_path / "crlf.asf").write_bytes(asf_text.replace("\n", "\r\n").rstrip("\r\n").encode())
    assert acclaim.read_asf(tmp_path / "crlf.asf") == acclaim.read_asf(CMU / "07" / "07.asf.gz")


SPEC_ASF = """\
# an ASF with the spec's less common features
:version 1.10
:name test
:units
  mass 2.0
  length 1.0
  angle rad
:documentation
  free text
:root
   axis ZYX
   order RZ RY RX TX TY TZ
   position 0.1 0.2 0.3
   orientation 0 0.5 0
:bonedata
  begin
     name spine
     dof rz rx
     limits (-1.0 1.0)
            (-inf inf)
     length 2.0
     id 7
     axis 0.1 0.2 0.3 ZXY
     direction 0 1 0
  end
  begin
     id 8
     name slider
     direction 1 0 0
     length 1.5
     axis 0 0 0 XYZ
     dof tx ty tz l
     limits (-1 1) (-2 2) (-3 3)
            (0 1)
     bodymass 3.5
     cofmass 0.75
  end
:hierarchy
  begin
    root spine
    spine slider
  end
"""


def test_spec_variants_key_order_subsets_units_and_masses(tmp_path):
    path = tmp_path / "spec.asf"
    path.write_text(SPEC_ASF)
    asf = acclaim.read_asf(path)
    assert not asf.degrees and asf.length_unit_m == pytest.approx(0.0254)
    assert asf.root == acclaim.AsfRoot(("RZ", "RY", "RX", "TX", "TY", "TZ"), "ZYX", (0.1, 0.2, 0.3), (0.0, 0.5, 0.0))
    spine, slider = asf.bones
    assert spine.dof == ("rz", "rx") and spine.limits == ((-1.0, 1.0), (-np.inf, np.inf)) and spine.id == 7
    assert spine.axis_order == "ZXY" and spine.axis == (0.1, 0.2, 0.3)
    assert slider.dof == ("tx", "ty", "tz", "l") and slider.limits[3] == (0.0, 1.0)
    assert slider.bodymass == 3.5 and slider.cofmass == 0.75
    acclaim.write_asf(tmp_path / "out.asf", asf)
    assert acclaim.read_asf(tmp_path / "out.asf") == asf
    skeleton = Skeleton.from_asf(asf)
    assert skeleton.channels[:6] == ((0, "rz"), (0, "ry"), (0, "rx"), (0, "tx"), (0, "ty"), (0, "tz"))
    assert skeleton.n_dofs == 6 + 2 + 4
    # Radians stay radians; a :RADIANS AMC reads as given.
    (tmp_path / "m.amc").write_text(
        ":FULLY-SPECIFIED\n:RADIANS\n1\nroot 0.1 0 0 1 2 3\nspine 0.5 -0.25\nslider 0 0 0 0.5\n"
    )
    amc = acclaim.read_amc(tmp_path / "m.amc")
    assert not amc.degrees
    motion = Motion.from_amc(skeleton, amc)
    assert motion.dofs[0, 0] == 0.1 and motion.dofs[0, 6] == 0.5 and motion.dofs[0, 3] == pytest.approx(0.0254)


@pytest.mark.parametrize(
    "text, line, fragment",
    [
        (":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 x\n", 4, "expected a number for root"),
        (":DEGREES\n1\nroot 1 2 3\n2\nroot 1 2\n", 5, "expected 3 values for root"),
        (":DEGREES\n1\nroot 1\nlfemur 1 2 3\n2\nroot 1\n", 5, "lacks bones lfemur"),
        (":DEGREES\n2\nroot 1\n1\nroot 1\n", 4, "not increasing"),
        (":DEGREES\nroot 1 2 3\n", 2, "expected a frame number"),
        (":BOGUS\n1\nroot 1\n", 1, "unknown AMC keyword"),
        (":DEGREES\n1\nroot nan\n", 3, "expected a finite number for root"),
        ("", None, "no frames"),
    ],
)
def test_amc_errors_name_file_line_and_expectation(tmp_path, text, line, fragment):
    path = tmp_path / "bad.amc"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        acclaim.read_amc(path)
    assert info.value.line == line and fragment in str(info.value) and "bad.amc" in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("length 1.5", "length -1", "negative bone length"),
        ("dof tx ty tz l", "dof tx ty tq", "dof must use"),
        ("     direction 1 0 0", "     direction 1 0", "direction needs 3 numbers"),
        ("    spine slider", "    spine ghost", "unknown bone 'ghost'"),
        ("     axis 0 0 0 XYZ", "     axis 0 0 0 XYW", "expected 'axis a b c XYZ'"),
        ("            (0 1)", "", "4 dofs but 3 limits"),
        ("  end\n:hierarchy", ":hierarchy", "inside a bone block"),
    ],
)
def test_asf_errors_name_the_problem(tmp_path, old, new, fragment):
    assert old in SPEC_ASF
    path = tmp_path / "bad.asf"
    path.write_text(SPEC_ASF.replace(old, new))
    with pytest.raises(FormatError, match="bad.asf") as info:
        acclaim.read_asf(path)
    assert fragment in str(info.value)


def test_corrupt_gzip_and_binary_are_format_errors(tmp_path):
    (tmp_path / "x.amc.gz").write_bytes(b"\x1f\x8b" + os.urandom(40))
    with pytest.raises(FormatError, match="gzip"):
        acclaim.read_amc(tmp_path / "x.amc.gz")
    (tmp_path / "y.asf").write_bytes(b":version 1.10\x00\x01")
    with pytest.raises(FormatError, match="binary"):
        acclaim.read_asf(tmp_path / "y.asf")


def test_amc_writer_streams_is_atomic_and_keeps_frames_on_interrupt(tmp_path):
    path = tmp_path / "live.amc"
    writer = acclaim.AmcWriter(path, ["root", "lfemur"])
    sizes = []
    for t in range(1, 2001):
        writer.write_frame(t, {"root": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0], "lfemur": [t * 0.5, 0.0, -1.0]})
        if t % 500 == 0:
            sizes.append(writer._target.tmp.stat().st_size)
    assert not path.exists()  # nothing under the final name until close
    assert sizes == sorted(sizes) and sizes[0] > 0  # frames reach the disk as they come
    writer.close()
    amc = acclaim.read_amc(path)
    assert amc.n_frames == 2000 and amc.values["lfemur"][-1, 0] == 1000.0
    assert not list(tmp_path.glob(".*.part"))

    with pytest.raises(RuntimeError):
        with acclaim.AmcWriter(tmp_path / "failed.amc", ["root"]) as w:
            w.write_frame(1, {"root": [0.0]})
            raise RuntimeError("capture crashed")
    assert not (tmp_path / "failed.amc").exists() and not list(tmp_path.glob(".*.part"))

    with pytest.raises(KeyboardInterrupt):
        with acclaim.AmcWriter(tmp_path / "stopped.amc", ["root"]) as w:
            for t in range(1, 11):
                w.write_frame(t, {"root": [float(t)]})
            raise KeyboardInterrupt
    assert acclaim.read_amc(tmp_path / "stopped.amc").n_frames == 10

    with pytest.raises(ValueError, match="increase"):
        with acclaim.AmcWriter(tmp_path / "order.amc", ["root"]) as w:
            w.write_frame(2, {"root": [0.0]})
            w.write_frame(2, {"root": [0.0]})


def test_gz_output_is_compressed_and_reads_back(tmp_path):
    path = tmp_path / "s.asf"
    path.write_text(SPEC_ASF)
    asf = acclaim.read_asf(path)
    acclaim.write_asf(tmp_path / "s.asf.gz", asf)
    assert (tmp_path / "s.asf.gz").read_bytes()[:2] == b"\x1f\x8b"
    assert acclaim.read_asf(tmp_path / "s.asf.gz") == asf


# ------------------------------------------------------------------ fuzzing: only FormatError, never a hang

_SHORT_AMC = None


def _fuzz_sources() -> tuple[list[str], list[str]]:
    if CMU.exists():
        asf = text_of(CMU / "07" / "07.asf.gz").splitlines()
        amc = text_of(CMU / "07" / "07_01.amc.gz").splitlines()[: 3 + 29 * 4]
    else:
        asf, amc = SPEC_ASF.splitlines(), ":DEGREES\n1\nroot 1 2 3 4 5 6\n2\nroot 1 2 3 4 5 6".splitlines()
    return asf, amc


ASF_LINES, AMC_LINES = _fuzz_sources()

mutation = st.one_of(
    st.tuples(st.just("delete"), st.integers(0, 10**6)),
    st.tuples(st.just("duplicate"), st.integers(0, 10**6)),
    st.tuples(st.just("swap"), st.integers(0, 10**6), st.integers(0, 10**6)),
    st.tuples(
        st.just("token"),
        st.integers(0, 10**6),
        st.integers(0, 10),
        st.sampled_from(
            [
                "",
                "(",
                ")",
                "-",
                "1e999",
                "nan",
                "inf",
                "XYZ",
                "begin",
                "end",
                ":root",
                "(1",
                "2)",
                "lfemur",
                "0x1",
                "é",
                "1.5.2",
            ]
        ),
    ),
    st.tuples(st.just("truncate"), st.integers(0, 10**7)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.text(max_size=20)),
)


def mutate(lines: list[str], mutations) -> str:
    lines = list(lines)
    for m in mutations:
        if not lines:
            break
        i = m[1] % len(lines)
        if m[0] == "delete":
            del lines[i]
        elif m[0] == "duplicate":
            lines.insert(i, lines[i])
        elif m[0] == "swap":
            j = m[2] % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
        elif m[0] == "token":
            tokens = lines[i].split()
            if tokens:
                tokens[m[2] % len(tokens)] = m[3]
                lines[i] = " ".join(tokens)
        elif m[0] == "truncate":
            text = "\n".join(lines)
            return text[: m[1] % (len(text) + 1)]
        elif m[0] == "insert":
            lines.insert(i, m[2])
    return "\n".join(lines)


@settings(max_examples=150, deadline=3000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(mutation, min_size=1, max_size=4))
def test_fuzzed_asf_raises_only_format_error(tmp_path, mutations):
    path = tmp_path / "fuzz.asf"
    path.write_bytes(mutate(ASF_LINES, mutations).encode("utf-8"))
    try:
        asf = acclaim.read_asf(path)
        Skeleton.from_asf(asf)
    except FormatError:
        pass


@settings(max_examples=150, deadline=3000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(mutation, min_size=1, max_size=4))
def test_fuzzed_amc_raises_only_format_error(tmp_path, mutations):
    path = tmp_path / "fuzz.amc"
    path.write_bytes(mutate(AMC_LINES, mutations).encode("utf-8"))
    try:
        acclaim.read_amc(path)
    except FormatError:
        pass
