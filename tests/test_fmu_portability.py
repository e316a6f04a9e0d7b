"""Portable FMU binaries (issue 26): every shared library an FMU ships, as packed in the .fmu
(plants and the native controller, FMI 3 and FMI 2), needs at most GLIBC_2.17 (the manylinux2014
baseline: Debian 11, Ubuntu 20.04, RHEL 8 and older) and links nothing but libc, libm and, where
threads are used, libpthread. A binary built on a newer glibc binds some libm and pthread
functions at newer symbol versions unless fmu_src/common/glibc_compat.h redirects them; this test
reads what the binaries actually need with objdump and readelf."""
from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from plant_models import ensure_fmu
from plant_models.fmu_build import PLATFORM_DIRS

pytestmark = pytest.mark.skipif(not (shutil.which("objdump") and shutil.which("readelf")),
                                reason="needs binutils (objdump, readelf)")

PLANTS = ("Pendulum", "Cartpole", "Vehicle")
MAX_GLIBC = (2, 17)
ALLOWED_NEEDED = {"libc.so.6", "libm.so.6", "libpthread.so.0", "ld-linux-x86-64.so.2"}


def glibc_versions(so: Path) -> dict[str, tuple[int, ...]]:
    """Symbol -> the GLIBC version it binds (objdump -T: the dynamic symbols, defined ones
    included, so a library's own exports must not carry GLIBC versions either)."""
    out = subprocess.run(["objdump", "-T", str(so)], capture_output=True, text=True, check=True).stdout
    found: dict[str, tuple[int, ...]] = {}
    for line in out.splitlines():
        m = re.search(r"\(?GLIBC_(\d+(?:\.\d+)+)\)?\s+(\S+)$", line)
        if m:
            found[m.group(2)] = tuple(int(p) for p in m.group(1).split("."))
    return found


def version_needs(so: Path) -> set[tuple[int, ...]]:
    """The GLIBC versions of the binary's version-needs section (readelf -V): what the loader
    checks before it resolves any symbol."""
    out = subprocess.run(["readelf", "-V", "-W", str(so)], capture_output=True, text=True, check=True).stdout
    section = out.split(".gnu.version_r", 1)[1] if ".gnu.version_r" in out else ""
    return {tuple(int(p) for p in v.split(".")) for v in re.findall(r"Name: GLIBC_(\d+(?:\.\d+)+)", section)}


def needed(so: Path) -> set[str]:
    out = subprocess.run(["readelf", "-d", "-W", str(so)], capture_output=True, text=True, check=True).stdout
    return set(re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out))


def packed_binaries(fmu: Path, version: int, dest: Path) -> list[Path]:
    """Every shared library in the .fmu under binaries/<platform>/, extracted to dest."""
    prefix = f"binaries/{PLATFORM_DIRS[version]}/"
    with zipfile.ZipFile(fmu) as zf:
        names = [n for n in zf.namelist() if n.startswith(prefix) and n.endswith(".so")]
        return [Path(zf.extract(n, dest)) for n in names]


def assert_portable(so: Path, threads: bool) -> None:
    symbols = glibc_versions(so)
    too_new = {s: ".".join(map(str, v)) for s, v in symbols.items() if v > MAX_GLIBC}
    assert not too_new, f"{so.name}: symbols bound after GLIBC_2.17: {too_new}"
    needs = version_needs(so)
    assert needs and max(needs) <= MAX_GLIBC, f"{so.name}: version needs {sorted(needs)}"
    libs = needed(so)
    assert libs <= ALLOWED_NEEDED, f"{so.name}: links {sorted(libs - ALLOWED_NEEDED)}"
    assert {"libc.so.6", "libm.so.6"} <= libs, f"{so.name}: NEEDED {sorted(libs)}"
    uses_pthread = any(s.startswith("pthread_create") for s in symbols)
    assert uses_pthread == threads, f"{so.name}: pthread_create used: {uses_pthread}"
    if threads:  # before glibc 2.34 pthread_create@GLIBC_2.2.5 lives in libpthread, not libc
        assert "libpthread.so.0" in libs, f"{so.name}: uses threads but NEEDED {sorted(libs)}"
        assert symbols["pthread_create"] == (2, 2, 5) and symbols["pthread_join"] == (2, 2, 5)


@pytest.mark.parametrize("version", [3, 2])
@pytest.mark.parametrize("plant", PLANTS)
def test_plant_fmu_binaries_portable(plant: str, version: int, tmp_path: Path) -> None:
    binaries = packed_binaries(ensure_fmu(plant, version), version, tmp_path)
    assert [b.name for b in binaries] == [f"{plant}.so"]
    assert_portable(binaries[0], threads=False)
    # the functions glibc_compat.h redirects are really bound at the old version where used
    for fn, v in glibc_versions(binaries[0]).items():
        if fn in ("exp", "log", "pow", "expf", "logf", "powf"):
            assert v == (2, 2, 5), (plant, fn, v)


@pytest.fixture(scope="module")
def native_controller_fmus(tmp_path_factory) -> dict[int, Path]:
    from toast_controller.export.native_fmu import build_native_controller_fmus

    d = tmp_path_factory.mktemp("portable_native_fmu")
    return build_native_controller_fmus("scenarios/library/models/pendulum_mlp.pt", "pendulum",
                                        {3: d / "tc3.fmu", 2: d / "tc2.fmu"})


@pytest.mark.parametrize("version", [3, 2])
def test_native_controller_fmu_binaries_portable(native_controller_fmus, version: int, tmp_path: Path) -> None:
    binaries = packed_binaries(native_controller_fmus[version], version, tmp_path)
    assert [b.name for b in binaries] == ["ToastControllerNative.so"]
    assert_portable(binaries[0], threads=True)
    # without glibc_compat.h these bind at 2.27 / 2.29 (exp, log, pow) and 2.34 (pthread)
    symbols = glibc_versions(binaries[0])
    assert {"expf", "pthread_create"} <= set(symbols)


def test_native_library_portable() -> None:
    """libtoast_native.so (the in-process controller, the same sources as the controller FMU)
    binds the same symbol versions, so both call the same libm code on any machine."""
    from toast_controller.native import ensure_library

    assert_portable(ensure_library(), threads=True)


def test_compat_header_is_what_binds_the_old_versions(tmp_path: Path) -> None:
    """A library calling exp, powf and pthread_create built with the FMUs' flags: with
    glibc_compat.h forced in it passes the check above; without it (on a glibc >= 2.34 host) the
    same check finds the newer versions, so the test above can fail."""
    import os

    from plant_models.fmu_build import FMU_SRC

    src = tmp_path / "probe.c"
    src.write_text("#include <math.h>\n#include <pthread.h>\n"
                   "static void *run(void *p) { return p; }\n"
                   "double probe(double x, float y)\n{\n    pthread_t t;\n    void *r = 0;\n"
                   "    if (pthread_create(&t, 0, run, &x) == 0) pthread_join(t, &r);\n"
                   "    return exp(x) + log(x) + pow(x, x) + (double)powf(y, y) + (r != 0);\n}\n")
    flags = ["-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
             "-Wl,--no-undefined"]
    libs = ["-lm", "-pthread"]
    ported, plain = tmp_path / "ported.so", tmp_path / "plain.so"
    subprocess.run(["cc", *flags, "-include", str(FMU_SRC / "common" / "glibc_compat.h"), str(src), "-o",
                    str(ported), *libs, "-Wl,--push-state,--no-as-needed", "-l:libpthread.so.0",
                    "-Wl,--pop-state"], check=True)
    subprocess.run(["cc", *flags, str(src), "-o", str(plain), *libs], check=True)
    assert_portable(ported, threads=True)
    host = tuple(int(p) for p in os.confstr("CS_GNU_LIBC_VERSION").split()[1].split(".")[:2])
    if host >= (2, 34):
        with pytest.raises(AssertionError, match="after GLIBC_2.17"):
            assert_portable(plain, threads=True)
        assert glibc_versions(plain)["pthread_create"] == (2, 34)


def test_old_libm_versions_compute_the_same_bits_on_this_glibc(tmp_path: Path) -> None:
    """Binding the GLIBC_2.2.5 versions changes no result on the build machine: on one glibc the
    old symbol is the new code behind the SVID error wrapper (tests/data/libm_versions.c; the
    10^7-argument run is in fmu_src/README.md "Portable binaries")."""
    exe = tmp_path / "libm_versions"
    subprocess.run(["cc", "-std=c99", "-O2", "-fno-builtin", str(Path(__file__).parent / "data" / "libm_versions.c"),
                    "-o", str(exe), "-lm"], check=True)
    out = subprocess.run([str(exe), "200000"], capture_output=True, text=True, check=True).stdout
    counts = {name: int(k) for name, k in (line.split() for line in out.splitlines())}
    assert len(counts) == 12 and {"exp", "log", "pow", "expf", "logf", "powf"} <= set(counts)
    assert counts == {name: 0 for name in counts}
