"""The SSP reader treats its file as untrusted: one test per class of what `rotpen.cosim` refuses.

Every malformed package is built here with zipfile (the zip directory forged where a test needs
a header that lies). Each refusal is a ValueError (CLI: one line on stderr, exit 2) that names
the element or the limit, nothing outside the package is read, and the temporary folder is
empty afterwards, also after Ctrl-C.
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import rotpen
import rotpen.fmu
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rotpen import cosim

needs_cargo = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")
ROOT = Path(__file__).resolve().parent.parent


@functools.cache
def base_ssd() -> str:
    return cosim.ssd_xml(cosim.system("observer"))


def units() -> list[str]:
    return sorted({c.unit for c in cosim.system("observer").components})


def pack(path: Path, ssd: str | bytes | None, entries: dict[str, bytes] | None = None) -> Path:
    """An .ssp: ``ssd`` as SystemStructure.ssd (None: no SSD) and ``entries`` (default: a stand-in
    for each FMU, enough for every refusal that comes before an FMU is extracted)."""
    if entries is None:
        entries = {f"resources/{u}.fmu": b"not an FMU: never read" for u in units()}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        if ssd is not None:
            zf.writestr("SystemStructure.ssd", ssd)
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


def forge(path: Path, name: str, *, size: int | None = None, flags: int | None = None) -> None:
    """Rewrites what the zip's directory (and the entry's local header) say about entry ``name``:
    its uncompressed size or its flags (bit 0: encrypted)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        local = zf.getinfo(name).header_offset
    pos = 0
    while True:
        pos = data.find(b"PK\x01\x02", pos)
        assert pos >= 0, name
        n = int.from_bytes(data[pos + 28:pos + 30], "little")
        if data[pos + 46:pos + 46 + n] == name.encode():
            break
        pos += 4
    if size is not None:
        data[pos + 24:pos + 28] = size.to_bytes(4, "little")
        data[local + 22:local + 26] = size.to_bytes(4, "little")
    if flags is not None:
        data[pos + 8:pos + 10] = flags.to_bytes(2, "little")
        data[local + 6:local + 8] = flags.to_bytes(2, "little")
    path.write_bytes(bytes(data))


def sub(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


@pytest.fixture
def tmpdir_empty(tmp_path, monkeypatch):
    """A temporary folder of its own for the runs of one test; the test checks it is left empty."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    if shutil.which("cargo") is None:
        pytest.skip("building FMUs needs cargo")
    return fmu_dir


def real_entries(fmus: Path, version: str = "3") -> dict[str, bytes]:
    return {f"resources/{u}.fmu": (fmus / f"fmi{version}" / f"{u}.fmu").read_bytes() for u in units()}


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


# ------------------------------------------------------------------------- names inside only


@pytest.mark.parametrize("source", ["{outside}", "../outside.fmu", "resources/../../outside.fmu", "./../outside.fmu",
                                    "file://{outside}", "C:/outside.fmu", "resources\\..\\outside.fmu", ""])
def test_a_component_source_outside_the_package_is_refused(tmp_path, tmpdir_empty, source):
    (tmp_path / "outside.fmu").write_bytes(b"an FMU outside the package")
    given = source.format(outside=tmp_path / "outside.fmu")
    ssd = sub(base_ssd(), 'source="resources/RotpenPlant.fmu"', f'source="{given}"')
    ssp = pack(tmp_path / "s.ssp", ssd)
    with pytest.raises(ValueError, match=r"Component 'plant' source .*(relative path|'\.\.'|backslash|empty)"):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())


@pytest.mark.parametrize("source", ["../outside.ssv", "{outside}", "sub/../../outside.ssv"])
def test_a_parameter_binding_source_outside_the_package_is_refused(tmp_path, source):
    outside = tmp_path / "outside.ssv"
    outside.write_text('<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
                       'version="1.0" name="x"><ssv:Parameters/></ssv:ParameterSet>')
    ssd = sub(base_ssd(), "<ssd:ParameterBinding>", f'<ssd:ParameterBinding source="{source.format(outside=outside)}">')
    ssd = re.sub(r"(<ssd:ParameterBinding source[^>]*>)\s*<ssd:ParameterValues>.*?</ssd:ParameterValues>", r"\1",
                 ssd, count=1, flags=re.S)
    for path in (pack(tmp_path / "s.ssp", ssd), tmp_path / "bare" / "SystemStructure.ssd"):
        if path.suffix == ".ssd":
            path.parent.mkdir()
            path.write_text(ssd)
        with pytest.raises(ValueError, match=r"Component 'plant' ParameterBinding #1 source .*(relative path|'\.\.')"):
            cosim.run(path, stop_time=0.01)


def test_a_parameter_set_inside_the_package_is_read(tmp_path):
    ssv = ('<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
           'version="1.0" name="x"><ssv:Parameters><ssv:Parameter name="m_p"><ssv:Real value="0.5"/>'
           '</ssv:Parameter></ssv:Parameters></ssv:ParameterSet>')
    ssd = sub(base_ssd(), "<ssd:ParameterBinding>", '<ssd:ParameterBinding source="resources/plant.ssv">')
    ssd = re.sub(r"(<ssd:ParameterBinding source[^>]*>)\s*<ssd:ParameterValues>.*?</ssd:ParameterValues>", r"\1",
                 ssd, count=1, flags=re.S)
    entries = {f"resources/{u}.fmu": b"x" for u in units()}
    ssp = pack(tmp_path / "s.ssp", ssd, {**entries, "resources/plant.ssv": ssv.encode()})
    with zipfile.ZipFile(ssp) as zf:
        zf.extract("SystemStructure.ssd", tmp_path / "x")
    pkg, loaded = cosim._load(ssp)
    pkg.close()
    assert loaded.parameters["plant"] == {"m_p": ("Real", "0.5")}
    with pytest.raises(ValueError, match="ParameterBinding #1 source 'resources/plant.ssv': the package has no entry"):
        cosim.run(pack(tmp_path / "t.ssp", ssd), stop_time=0.01)


def test_a_link_out_of_the_folder_of_a_bare_ssd_is_refused(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    for u in units():
        (outside / f"{u}.fmu").write_bytes(b"x")
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "resources").symlink_to(outside, target_is_directory=True)
    (bare / "SystemStructure.ssd").write_text(base_ssd())
    with pytest.raises(ValueError, match="leaves the folder of the .ssd through a link"):
        cosim.run(bare / "SystemStructure.ssd", stop_time=0.01)


# ------------------------------------------------------------------------------ bounded sizes


def test_sizes_are_checked_from_the_zip_directory_before_anything_is_extracted(tmp_path, tmpdir_empty):
    # A 3 GB FMU entry (as the directory says): refused before a byte is copied.
    ssp = pack(tmp_path / "big.ssp", base_ssd())
    forge(ssp, "resources/RotpenPlant.fmu", size=3_000_000_000)
    with pytest.raises(ValueError, match=r"entry 'resources/RotpenPlant.fmu' holds 3000000000 bytes, more than "
                                         f"{cosim.MAX_ENTRY_BYTES}"):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())
    # SystemStructure.ssd itself: a real 40 MB comment (40 kB compressed).
    ssd = base_ssd().replace("<ssd:System ", "<!--" + "x" * (40 * 2**20) + "--><ssd:System ", 1)
    ssp = pack(tmp_path / "comment.ssp", ssd)
    assert ssp.stat().st_size < 2**20
    with pytest.raises(ValueError, match=rf"SystemStructure.ssd.* holds {len(ssd)} bytes, more than "
                                         f"{cosim.MAX_XML_BYTES}"):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())


def test_an_archive_with_too_many_entries_is_refused_before_its_directory_is_read(tmp_path):
    entries = {f"resources/{u}.fmu": b"x" for u in units()}
    entries.update({f"junk/{k}": b"" for k in range(cosim.MAX_ENTRIES)})
    ssp = pack(tmp_path / "many.ssp", base_ssd(), entries)
    n = cosim.MAX_ENTRIES
    with pytest.raises(ValueError, match=rf"lists {n + 5} entries .* more than the {n}"):
        cosim.run(ssp, stop_time=0.01)


def fmu_with(fmus: Path, unit: str, change) -> bytes:
    """The bytes of ``unit``'s FMU 3 after ``change(entries)`` edits its {name: bytes}."""
    with zipfile.ZipFile(fmus / "fmi3" / f"{unit}.fmu") as zf:
        entries = {i.filename: zf.read(i) for i in zf.infolist()}
    change(entries)
    path = fmus.parent / f"edited-{os.getpid()}-{time.monotonic_ns()}.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    data = path.read_bytes()
    path.unlink()
    return data


@needs_cargo
def test_an_fmu_inside_is_bounded_and_checked_as_the_package_is(fmus, tmp_path, tmpdir_empty):
    ssd = base_ssd()

    def with_plant(data: bytes, name: str = "x.ssp") -> Path:
        return pack(tmp_path / name, ssd, {**real_entries(fmus), "resources/RotpenPlant.fmu": data})

    # A 2 GB file inside the FMU, as its directory says: refused before extracting.
    inner = tmp_path / "inner.fmu"
    inner.write_bytes(fmu_with(fmus, "RotpenPlant", lambda e: None))
    forge(inner, "binaries/x86_64-linux/RotpenPlant.so", size=2_000_000_000)
    cases = [(with_plant(inner.read_bytes(), "big.ssp"), r"'binaries/x86_64-linux/RotpenPlant.so' holds 2000000000 "
                                                         rf"bytes, more than {cosim.MAX_ENTRY_BYTES}")]
    # A header that claims fewer bytes than the entry holds: the copy stops there, the CRC fails.
    inner.write_bytes(fmu_with(fmus, "RotpenPlant", lambda e: None))
    forge(inner, "modelDescription.xml", size=100)
    cases.append((with_plant(inner.read_bytes(), "short.ssp"), "not a valid zip archive"))
    # Names inside the FMU stay inside it.
    for bad in ("../escaped.txt", "/tmp/escaped.txt", "binaries/../../escaped.txt"):
        cases.append((with_plant(fmu_with(fmus, "RotpenPlant", lambda e, b=bad: e.update({b: b"x"})),
                                 f"n{len(cases)}.ssp"), r"entry .*(relative path|'\.\.')"))
    # Too many entries in the FMU.
    cases.append((with_plant(fmu_with(fmus, "RotpenPlant", lambda e: e.update(
        {f"resources/{k}": b"" for k in range(cosim.MAX_ENTRIES)})), "many.ssp"), "more than the 10000"))
    # Its library named through the model identifier: it must be a C identifier.
    def evil_ident(e):
        e["modelDescription.xml"] = e["modelDescription.xml"].replace(b'modelIdentifier="RotpenPlant"',
                                                                      b'modelIdentifier="../../../../tmp/evil"')
    cases.append((with_plant(fmu_with(fmus, "RotpenPlant", evil_ident), "ident.ssp"),
                  "modelIdentifier .* is not a C identifier|invalid modelDescription"))
    def doctype(e):
        e["modelDescription.xml"] = e["modelDescription.xml"].replace(
            b"<fmiModelDescription", b'<!DOCTYPE x [<!ENTITY a "aaaa">]><fmiModelDescription', 1)
    cases.append((with_plant(fmu_with(fmus, "RotpenPlant", doctype), "dtd.ssp"), "document type declaration"))
    cases.append((with_plant(fmu_with(fmus, "RotpenPlant", lambda e: e.pop("binaries/x86_64-linux/RotpenPlant.so")),
                             "nolib.ssp"), "cannot load the FMU's binary"))
    cases.append((with_plant(b"not a zip", "notzip.ssp"), "not a valid zip archive"))
    cwd = os.getcwd()
    for ssp, msg in cases:
        with pytest.raises(ValueError, match=rf"Component 'plant' \(resources/RotpenPlant.fmu\).*{msg}"):
            cosim.run(ssp, stop_time=0.01)
        assert not any(tmpdir_empty.iterdir()), ssp
        assert os.getcwd() == cwd  # fmpy changes into the binaries' folder to load them
    assert not (Path("/tmp") / "escaped.txt").exists() and not (tmp_path / "escaped.txt").exists()


@needs_cargo
def test_what_one_run_extracts_is_bounded_in_all(fmus, tmp_path, tmpdir_empty, monkeypatch):
    ssp = pack(tmp_path / "s.ssp", base_ssd(), real_entries(fmus))
    monkeypatch.setattr(cosim, "MAX_EXTRACTED_BYTES", 3 * 2**20)  # about two of the four FMUs
    with pytest.raises(ValueError, match="would pass the limit of 3145728 bytes for one run"):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())
    # Empty files count too (their place on disk): 1000 of them in one FMU pass 3 MiB.
    many = fmu_with(fmus, "RotpenPlant", lambda e: e.update({f"resources/{k}": b"" for k in range(1000)}))
    with zipfile.ZipFile(io.BytesIO(many)) as zf:
        assert [i.file_size for i in zf.infolist() if i.filename.startswith("resources/")] == [0] * 1000
    monkeypatch.setattr(cosim, "MAX_EXTRACTED_BYTES", 3 * 2**20 + 2**20)
    ssp = pack(tmp_path / "many.ssp", base_ssd(), {**real_entries(fmus), "resources/RotpenPlant.fmu": many})
    with pytest.raises(ValueError, match=r"Component 'plant' .*would pass the limit of 4194304 bytes"):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())


# -------------------------------------------------------------------------- not regular files


def test_a_fifo_a_folder_or_a_device_is_refused_without_hanging(tmp_path):
    fifo_ssp, fifo_ssd = tmp_path / "in.ssp", tmp_path / "in.ssd"
    os.mkfifo(fifo_ssp)
    os.mkfifo(fifo_ssd)
    folder = tmp_path / "folder.ssp"
    folder.mkdir()
    bare = tmp_path / "bare"
    (bare / "resources").mkdir(parents=True)
    (bare / "SystemStructure.ssd").write_text(base_ssd())
    for u in units():
        os.mkfifo(bare / "resources" / f"{u}.fmu")
    cases = [(fifo_ssp, "not a regular file"), (fifo_ssd, "not a regular file"), (folder, "is a folder"),
             (Path("/dev/zero"), "not a regular file"), (bare / "SystemStructure.ssd", "not a regular file")]
    for path, msg in cases:
        r = subprocess.run([sys.executable, "-m", "rotpen", "cosim", str(path), "--stop", "0.01"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and msg in r.stderr and r.stderr.count("\n") == 1, (path, r.stderr)


# -------------------------------------------------------------------------------- malformed SSD

S = base_ssd  # the cases below edit the observer diagram's SSD
MALFORMED = {
    "not xml": (lambda: "<ssd:System", "not valid XML"),
    "entity expansion": (lambda: '<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;">]>'
                         + S().split("?>", 1)[1], "document type declaration"),
    "wrong root": (lambda: S().replace("ssd:SystemStructureDescription", "ssd:Other"), "the root element is"),
    "root without namespace": (lambda: '<SystemStructureDescription name="x"><System name="x"/>'
                               '</SystemStructureDescription>', "the root element is <SystemStructureDescription>"),
    "no system": (lambda: re.sub(r"<ssd:System .*</ssd:System>", "", S(), flags=re.S), "needs one ssd:System"),
    "component without name": (lambda: sub(S(), '<ssd:Component name="plant" ', "<ssd:Component "),
                               "Component #1 has no name"),
    "component without source": (lambda: sub(S(), ' source="resources/RotpenPlant.fmu"', ""),
                                 "Component 'plant' has no source"),
    "two components of one name": (lambda: sub(S(), '<ssd:Component name="reference"', '<ssd:Component name="plant"'),
                                   "Component 'plant': a second component of that name"),
    "not an fmu": (lambda: sub(S(), 'type="application/x-fmu-sharedlibrary"', 'type="application/x-ssp-package"'),
                   "Component 'plant': type 'application/x-ssp-package' is not supported"),
    "model exchange": (lambda: sub(S(), '<ssd:Component name="plant" ', '<ssd:Component name="plant" '
                                   'implementation="ModelExchange" '), "implementation 'ModelExchange'"),
    "nested system": (lambda: sub(S(), "<ssd:Elements>", '<ssd:Elements><ssd:System name="inner"/>'),
                      r"element <\{[^}]*\}System> \(#1 in Elements\) is not supported"),
    "component without namespace": (lambda: sub(S(), "<ssd:Elements>",
                                                '<ssd:Elements><Component name="x" source="y"/>'),
                                    r"element <Component> \(#1 in Elements\) is not supported"),
    "connector kind": (lambda: sub(S(), '<ssd:Connector name="theta" kind="output">',
                                   '<ssd:Connector name="theta" kind="sideways">'),
                       "Component 'plant': Connector 'theta' has kind 'sideways'"),
    "connector without name": (lambda: sub(S(), '<ssd:Connector name="theta" kind="output">',
                                           '<ssd:Connector kind="output">'), "Connector #1 has no name"),
    "parameter without name": (lambda: sub(S(), '<ssv:Parameter name="m_p">', "<ssv:Parameter>"),
                               r"Component 'plant' ParameterBinding #1: Parameter #\d+ has no name"),
    "parameter without namespace": (lambda: sub(sub(S(), '<ssv:Parameter name="m_p">', '<Parameter name="m_p">'),
                                                '<ssv:Real value="0.127" />\n                  </ssv:Parameter>',
                                                '<ssv:Real value="0.127" />\n                  </Parameter>'),
                                    r"element <Parameter> \(#\d+\) is not a Parameter in the namespace"),
    "value without namespace": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<Real value="0.127" />'),
                                r"Parameter 'm_p' needs one value element .* found <Real>"),
    "two values": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<ssv:Real value="0.127" /><ssv:Real value="1" />'),
                   "Parameter 'm_p' needs one value element"),
    "string parameter": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<ssv:String value="heavy" />'),
                         "Parameter 'm_p': ssv:String is not supported"),
    "value missing": (lambda: sub(S(), '<ssv:Real value="0.127" />', "<ssv:Real />"),
                      "Parameter 'm_p' ssv:Real value has no value"),
    "both source and values": (lambda: sub(S(), "<ssd:ParameterBinding>", '<ssd:ParameterBinding source="p.ssv">'),
                               "has both a source and ParameterValues"),
    "parameter mapping": (lambda: sub(S(), "</ssd:ParameterValues>", "</ssd:ParameterValues><ssd:ParameterMapping/>"),
                          "a ParameterMapping is not supported"),
    "binding type": (lambda: sub(S(), "<ssd:ParameterBinding>", '<ssd:ParameterBinding type="text/csv">'),
                     "ParameterBinding #1: type 'text/csv' is not supported"),
    "connection into a parameter": (lambda: sub(S(), 'endElement="plant" endConnector="V_m"',
                                                'endElement="plant" endConnector="m_p"'),
                                    r"Connection #12 \(feedback.V -> plant.m_p\) ends at plant.m_p, declared as "
                                    "parameter"),
    "output to output": (lambda: sub(S(), 'endElement="observer" endConnector="y_theta"',
                                     'endElement="observer" endConnector="xhat.theta"'),
                         r"Connection #1 \(plant.theta -> observer.xhat.theta\) ends at observer.xhat.theta, declared "
                         "as output"),
    "starts at an input": (lambda: sub(S(), 'startElement="plant" startConnector="theta"',
                                       'startElement="plant" startConnector="V_m"'),
                           "starts at plant.V_m, declared as input"),
    "two connections into one input": (lambda: sub(S(), "</ssd:Connections>", '<ssd:Connection startElement="plant" '
                                                   'startConnector="alpha" endElement="observer" '
                                                   'endConnector="y_theta" /></ssd:Connections>'),
                                       r"Connection #14 \(plant.alpha -> observer.y_theta\): observer.y_theta is "
                                       r"already the end of Connection #1 \(plant.theta -> observer.y_theta\)"),
    "connection without end": (lambda: sub(S(), ' endConnector="y_theta"', ""), "Connection #1 has no endConnector"),
    "connection to the system": (lambda: sub(S(), 'startElement="plant" startConnector="theta"',
                                             'startConnector="theta"'),
                                 "Connection #1 has no startElement .*system's own connectors"),
    "connection to nothing": (lambda: sub(S(), 'endElement="observer" endConnector="y_theta"',
                                          'endElement="ghost" endConnector="y_theta"'), "no Component 'ghost'"),
    "connection without namespace": (lambda: sub(S(), "<ssd:Connections>", '<ssd:Connections><Connection/>'),
                                     r"Connections: element <Connection> \(#1\) is not a Connection"),
    "step missing": (lambda: sub(S(), '<rotpen:FixedStepMaster stepSize="0.001" />', "<rotpen:FixedStepMaster />"),
                     "FixedStepMaster has no stepSize"),
    "step 0": (lambda: sub(S(), 'stepSize="0.001"', 'stepSize="0"'), "FixedStepMaster stepSize must be > 0, got '0'"),
    "step -1": (lambda: sub(S(), 'stepSize="0.001"', 'stepSize="-1e-3"'), "stepSize must be > 0"),
    "step nan": (lambda: sub(S(), 'stepSize="0.001"', 'stepSize="NaN"'), "stepSize must be a finite number"),
    "step inf": (lambda: sub(S(), 'stepSize="0.001"', 'stepSize="1e400"'), "stepSize must be a finite number"),
    "osp step 0": (lambda: re.sub(r'<ssc:Annotation type="org.rotpen.cosim">.*?</ssc:Annotation>', "",
                                  S().replace('baseStepSize="0.001"', 'baseStepSize="0"'), flags=re.S),
                   "FixedStepAlgorithm baseStepSize must be > 0"),
    "stop 0": (lambda: sub(S(), 'stopTime="35.0"', 'stopTime="0"'), "DefaultExperiment stopTime must be > 0"),
    "stop text": (lambda: sub(S(), 'stopTime="35.0"', 'stopTime="soon"'), "stopTime must be a finite number"),
    "start 1": (lambda: sub(S(), 'startTime="0.0"', 'startTime="1"'), "startTime '1': the master starts at 0"),
    "boolean maybe": (lambda: sub(S(), '<ssv:Boolean value="false" />', '<ssv:Boolean value="maybe" />'),
                      r"Parameter 'saturate' ssv:Boolean value must be true, false, 1 or 0 .* got 'maybe'"),
    "boolean yes": (lambda: sub(S(), '<ssv:Boolean value="false" />', '<ssv:Boolean value="yes" />'),
                    "must be true, false, 1 or 0"),
    "boolean True": (lambda: sub(S(), '<ssv:Boolean value="false" />', '<ssv:Boolean value="True" />'),
                     "must be true, false, 1 or 0"),
    "integer 1.5": (lambda: sub(S(), '<ssv:Integer value="2" />', '<ssv:Integer value="1.5" />'),
                    r"Parameter 'substeps' ssv:Integer value must be a 32-bit integer, got '1.5'"),
    "integer 2**31": (lambda: sub(S(), '<ssv:Integer value="2" />', '<ssv:Integer value="2147483648" />'),
                      "must be a 32-bit integer"),
    "real with underscores": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<ssv:Real value="1_0" />'),
                              "Parameter 'm_p' ssv:Real value must be a finite number, got '1_0'"),
    "real inf": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<ssv:Real value="INF" />'),
                 "must be a finite number, got 'INF'"),
    "real in another script": (lambda: sub(S(), '<ssv:Real value="0.127" />', '<ssv:Real value="١" />'),
                               "must be a finite number"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_ssd_is_refused_with_the_element_named(case, tmp_path, tmpdir_empty, capsys):
    make, msg = MALFORMED[case]
    ssd = make()
    ssp = pack(tmp_path / "s.ssp", ssd)
    with pytest.raises(ValueError, match=msg):
        cosim.run(ssp, stop_time=0.01)
    assert not any(tmpdir_empty.iterdir())
    # The same from a bare .ssd, and through the CLI as one line.
    bare = tmp_path / "bare"
    (bare / "resources").mkdir(parents=True)
    (bare / "SystemStructure.ssd").write_text(ssd)
    for u in units():
        (bare / "resources" / f"{u}.fmu").write_bytes(b"x")
    assert cosim.main([str(bare / "SystemStructure.ssd"), "--stop", "0.01"]) == 2
    assert re.search(msg, one_line(capsys))


def test_the_package_itself_is_checked(tmp_path):
    cases = [(pack(tmp_path / "nossd.ssp", None), "the package has no entry 'SystemStructure.ssd'"),
             (pack(tmp_path / "nofmu.ssp", base_ssd(), {}), r"Component 'plant' source: the package has no entry "
                                                           "'resources/RotpenPlant.fmu'")]
    (tmp_path / "text.ssp").write_text("not a zip")
    (tmp_path / "empty.ssp").write_bytes(b"")
    cases += [(tmp_path / "text.ssp", "is not a valid zip archive"), (tmp_path / "empty.ssp", "not a valid zip")]
    dup = tmp_path / "dup.ssp"
    with zipfile.ZipFile(dup, "w") as zf:
        zf.writestr("SystemStructure.ssd", base_ssd())
        with pytest.warns(UserWarning, match="Duplicate name"):
            zf.writestr("SystemStructure.ssd", base_ssd())
    cases.append((dup, "more than one entry 'SystemStructure.ssd'"))
    enc = pack(tmp_path / "enc.ssp", base_ssd())
    forge(enc, "SystemStructure.ssd", flags=1)
    cases.append((enc, "entry 'SystemStructure.ssd' is encrypted"))
    cases.append((tmp_path / "nothere.ssp", "no such file"))
    for path, msg in cases:
        with pytest.raises(ValueError, match=msg):
            cosim.run(path, stop_time=0.01)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_edit_of_an_ssd_is_read_or_refused_with_a_value_error(tmp_path, data):
    """Random edits (a span replaced by random text, often XML syntax) anywhere in the SSD: the
    reader returns a system or raises ValueError, nothing else."""
    text = base_ssd()
    start = data.draw(st.integers(0, len(text) - 1))
    length = data.draw(st.integers(0, 40))
    new = data.draw(st.text(alphabet=st.sampled_from(list('<>/="\'&;!?-: abcdefghijklmnopqrstuvwxyz0189.ssd'
                                                          "ssvssc")), max_size=30))
    ssd = text[:start] + new + text[start + length:]
    ssp = pack(tmp_path / "fuzz.ssp", ssd.encode("utf-8", "surrogatepass"))
    try:
        files = cosim.input_files(ssp)
    except ValueError as e:
        assert str(e)
    else:
        assert files == [ssp]


# ---------------------------------------------------------------------- what the units answer


@needs_cargo
def test_an_fmu_error_status_is_one_line_with_the_fmus_own_message(fmus, tmp_path, tmpdir_empty, capsys):
    ssd = sub(base_ssd(), '<ssv:Real value="0.127" />', '<ssv:Real value="-1.0" />')  # plant m_p
    for version in ("2", "3"):
        ssp = pack(tmp_path / f"s{version}.ssp", ssd, real_entries(fmus, version))
        with pytest.raises(ValueError) as e:
            cosim.run(ssp, stop_time=0.01)
        setter = "fmi2SetReal" if version == "2" else "fmi3SetFloat64"
        assert re.fullmatch(rf"component 'plant': {setter} returned error: .*m_p = -1 is below its minimum .*",
                            str(e.value)), e.value
        assert "failed with status" not in str(e.value)
        assert not any(tmpdir_empty.iterdir())
        assert cosim.main([str(ssp), "--stop", "0.01"]) == 2
        assert "m_p = -1 is below its minimum" in one_line(capsys)


@needs_cargo
def test_connections_and_bindings_are_checked_against_the_fmus(fmus, tmp_path, tmpdir_empty):
    # Without the SSD's Connectors, what the FMU declares decides.
    bare = re.sub(r"<ssd:Connectors>.*?</ssd:Connectors>", "", base_ssd(), flags=re.S)
    entries = real_entries(fmus)
    cases = {
        "into a parameter": (sub(bare, 'endElement="plant" endConnector="V_m"',
                                 'endElement="plant" endConnector="m_p"'),
                             r"plant.m_p is of causality parameter in its FMU, the connection needs an input"),
        "output to output": (sub(bare, 'endElement="observer" endConnector="y_theta"',
                                 'endElement="observer" endConnector="xhat.theta"'),
                             "observer.xhat.theta is of causality output in its FMU, the connection needs an input"),
        "unknown variable": (sub(bare, 'endElement="observer" endConnector="y_theta"',
                                 'endElement="observer" endConnector="nothing"'),
                             "the FMU of 'observer' has no variable 'nothing'"),
        "types differ": (sub(bare, 'startElement="plant" startConnector="theta" endElement="observer"',
                             'startElement="reference" startConnector="waypoint_index" endElement="observer"'),
                         "the output is Integer, the input Real"),
        "binding to an output": (sub(bare, '<ssv:Parameter name="m_p">', '<ssv:Parameter name="theta">'),
                                 "ParameterBinding of 'theta': it is of causality output in the FMU"),
        "binding of another type": (sub(bare, '<ssv:Real value="0.127" />', '<ssv:Boolean value="true" />'),
                                    "the binding gives a value of type Boolean, the FMU's variable is of type Real"),
        "binding to nothing": (sub(bare, '<ssv:Parameter name="m_p">', '<ssv:Parameter name="m_q">'),
                               "no variable 'm_q' for a parameter binding"),
    }
    for case, (ssd, msg) in cases.items():
        with pytest.raises(ValueError, match=msg):
            cosim.run(pack(tmp_path / "s.ssp", ssd, entries), stop_time=0.01)
        assert not any(tmpdir_empty.iterdir()), case
    # An Integer value for a Real parameter is exact: taken.
    ssd = sub(base_ssd(), '<ssv:Real value="0.127" />', '<ssv:Integer value="1" />')
    assert cosim.run(pack(tmp_path / "int.ssp", ssd, entries), stop_time=0.002)["time"].size == 3


# ------------------------------------------------------------------------ the run's arguments


def test_the_tick_cap_is_rotpen_runs():
    assert cosim.MAX_STEPS == rotpen._core.MAX_STEPS
    with pytest.raises(ValueError, match=rf"cap of {cosim.MAX_STEPS} ticks per run"):
        rotpen.run({"name": "x", "dt": 1e-3, "duration": (cosim.MAX_STEPS + 1) * 1e-3})
    assert cosim._ticks(cosim.MAX_STEPS * 1e-3, 1e-3) == cosim.MAX_STEPS
    with pytest.raises(ValueError, match=rf"more than the cap of {cosim.MAX_STEPS} ticks per run"):
        cosim._ticks((cosim.MAX_STEPS + 1) * 1e-3, 1e-3)


@pytest.mark.parametrize(("args", "msg"), [
    (["--stop", "inf"], "--stop must be a finite number of seconds > 0, got inf"),
    (["--stop", "nan"], "--stop must be a finite number"),
    (["--stop=-1"], "--stop must be a finite number of seconds > 0"),
    (["--stop", "0"], "--stop must be a finite number of seconds > 0"),
    (["--step", "0"], "--step must be a finite number of seconds > 0, got 0"),
    (["--step=-inf"], "--step must be a finite number"),
    (["--stop", "1e9"], "is 1e\\+12 steps, more than the cap of 100000000 ticks per run"),
    (["--stop", "1", "--step", "1e-300"], "more than the cap of 100000000 ticks per run"),
    (["--stop", "0.01", "--step", "0.003"], "not a whole number of steps of 0.003 s"),
    (["--stop", "1e-4"], "shorter than one step"),
])
def test_stop_and_step_are_checked_before_anything_is_allocated(args, msg, tmp_path, tmpdir_empty, capsys):
    ssp = pack(tmp_path / "s.ssp", base_ssd())
    assert cosim.main([str(ssp), *args]) == 2
    assert re.search(msg, one_line(capsys))
    assert not any(tmpdir_empty.iterdir())


@pytest.mark.parametrize(("stop", "step"), [(True, None), ("5", None), (None, 1j), (np.nan, None), (None, -1.0)])
def test_run_refuses_what_is_not_a_time(tmp_path, stop, step):
    with pytest.raises(ValueError, match="stop_time|step"):
        cosim.run(pack(tmp_path / "s.ssp", base_ssd()), stop_time=stop, step=step)
    with pytest.raises(ValueError, match="ssp must be the path"):
        cosim.run(b"\x00", stop_time=1.0)


def test_a_missing_file_is_one_clear_line(capsys):
    assert cosim.main(["nothere.ssp"]) == 2
    assert one_line(capsys) == "rotpen cosim: error: the system file nothere.ssp: no such file"


# ------------------------------------------------------------------------------ the CSV's path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@needs_cargo
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(fmus, tmp_path, capsys):
    ssp = cosim.write_ssp("observer", fmus / "fmi3", tmp_path / "observer.ssp")
    before = digest(ssp)
    (tmp_path / "link.csv").symlink_to(ssp)
    os.link(ssp, tmp_path / "hard.csv")
    bare = tmp_path / "bare"
    with zipfile.ZipFile(ssp) as zf:
        zf.extractall(bare)
    fmu = bare / "resources" / "RotpenPlant.fmu"
    kept = {p: digest(p) for p in (bare / "SystemStructure.ssd", fmu)}
    cases = [(ssp, ssp), (ssp, tmp_path / "link.csv"), (ssp, tmp_path / "hard.csv"),
             (bare / "SystemStructure.ssd", bare / "SystemStructure.ssd"), (bare / "SystemStructure.ssd", fmu)]
    for src, out in cases:
        assert cosim.main([str(src), "--stop", "0.01", "--out", str(out)]) == 2
        err = one_line(capsys)
        assert "is the run's input" in err and "would destroy it" in err, err
    assert digest(ssp) == before and all(digest(p) == d for p, d in kept.items())


@needs_cargo
def test_an_output_that_cannot_be_written_is_one_line_and_leaves_nothing(fmus, tmp_path, capsys):
    ssp = cosim.write_ssp("observer", fmus / "fmi3", tmp_path / "observer.ssp")
    cases = [(tmp_path / "missing" / "o.csv", "the folder .* does not exist"), (tmp_path, "is a folder"),
             (Path("/dev/full"), "is not a regular file"), (Path("/proc/o.csv"), "could not be written")]
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() != 0:  # root writes there anyway
        cases.append((ro / "o.csv", "is not writable"))
    for out, msg in cases:
        assert cosim.main([str(ssp), "--stop", "0.01", "--out", str(out)]) == 2
        assert re.search(msg, one_line(capsys)), out
    assert not list(ro.iterdir())
    ok = tmp_path / "o.csv"
    assert cosim.main([str(ssp), "--stop", "0.01", "--out", str(ok)]) == 0
    assert capsys.readouterr().out.strip() == str(ok)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".o.csv")] == []


# ----------------------------------------------------------------------- the temporary folder


@needs_cargo
def test_an_interrupt_in_the_loop_leaves_no_temporary_files(fmus, tmp_path, tmpdir_empty, monkeypatch):
    ssp = cosim.write_ssp("observer", fmus / "fmi3", tmp_path / "observer.ssp")
    calls = []
    do_step = cosim._Unit.do_step

    def interrupted(self, t, h):
        calls.append(t)
        if len(calls) == 10:
            raise KeyboardInterrupt
        do_step(self, t, h)

    monkeypatch.setattr(cosim._Unit, "do_step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cosim.run(ssp, stop_time=1.0)
    assert len(calls) == 10 and not any(tmpdir_empty.iterdir())


@needs_cargo
def test_ctrl_c_ends_the_command_politely_with_nothing_left(fmus, tmp_path):
    ssp = cosim.write_ssp("observer", fmus / "fmi3", tmp_path / "observer.ssp")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "o.csv"
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen([sys.executable, "-m", "rotpen", "cosim", str(ssp), "--stop", "200", "--out", str(out)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not any(tmp.glob("rotpen-cosim-*/unit3/binaries")) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # in the loop
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert err.strip() == "rotpen cosim: interrupted; nothing was written"
    assert not any(tmp.iterdir()) and not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.csv")]


@needs_cargo
def test_the_units_logger_is_their_own_not_the_process_wide_one(fmus, tmp_path):
    """fmpy's FMI 2 logger proxy keeps one logger per process: had the master installed its own
    there, every later fmpy instance would log into a freed callback (a segmentation fault). Run
    in a subprocess, so a crash fails this test instead of killing pytest."""
    ssd = sub(base_ssd(), '<ssv:Real value="0.127" />', '<ssv:Real value="-1.0" />')
    ssp = pack(tmp_path / "s2.ssp", ssd, real_entries(fmus, "2"))
    script = f"""
import gc
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from rotpen import cosim
for _ in range(2):
    try:
        cosim.run({str(ssp)!r}, stop_time=0.01)
    except ValueError as e:
        assert "m_p = -1 is below its minimum" in str(e), e
gc.collect()
fmu = {str(fmus / "fmi2" / "RotpenPlant.fmu")!r}
md = read_model_description(fmu)
f = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="RotpenPlant")
f.instantiate()  # fmpy's default callbacks: its logger prints the message
vr = next(v.valueReference for v in md.modelVariables if v.name == "m_p")
try:
    f.setReal([vr], [-1.0])
except FMICallException:
    print("refused")
f.freeInstance()
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ))
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert "m_p = -1 is below its minimum" in r.stdout and r.stdout.strip().endswith("refused"), r.stdout
