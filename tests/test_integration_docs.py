"""docs/integration.md's advice for a non-Python FMU importer: the controller FMU's shared library
(pythonfmu3's libpythonfmu-export.so) does not link libpython, so a C host that `dlopen`s it needs
libpython preloaded (LD_PRELOAD); putting it on LD_LIBRARY_PATH does not help. The docs say so."""
from __future__ import annotations

import shutil
import subprocess
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DLOPEN_C = r"""
#include <dlfcn.h>
#include <stdio.h>
int main(int argc, char **argv) {
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { printf("dlopen failed: %s\n", dlerror()); return 1; }
    printf("loaded\n");
    return 0;
}
"""


def _export_library() -> Path | None:
    try:
        import pythonfmu3
    except ImportError:
        return None
    found = sorted(Path(pythonfmu3.__file__).parent.glob("resources/binaries/x86_64-linux/*.so"))
    return found[0] if found else None


def test_docs_tell_a_non_python_host_to_preload_libpython():
    text = (REPO / "docs" / "integration.md").read_text()
    section = text[text.index("### What the importing machine needs"):]
    section = section[: section.index("\n### ", 4)]
    assert "LD_PRELOAD" in section
    assert "put it on `LD_LIBRARY_PATH`" not in section and "does not help" in section


@pytest.mark.skipif(shutil.which("gcc") is None or _export_library() is None
                    or not sysconfig.get_config_var("INSTSONAME")
                    or not sysconfig.get_config_var("Py_ENABLE_SHARED"),
                    reason="needs gcc, pythonfmu3's Linux binary and a shared-library CPython")
def test_c_host_loads_the_fmu_library_only_with_libpython_preloaded(tmp_path):
    lib = _export_library()
    libdir = sysconfig.get_config_var("LIBDIR")
    libpython = Path(libdir) / sysconfig.get_config_var("INSTSONAME")
    assert libpython.is_file()
    needed = subprocess.run(["readelf", "-d", str(lib)], capture_output=True, text=True).stdout
    assert not [l for l in needed.splitlines() if "NEEDED" in l and "libpython3" in l]  # nothing asks for libpython
    src = tmp_path / "dl.c"
    src.write_text(DLOPEN_C)
    exe = tmp_path / "dl"
    subprocess.run(["gcc", "-o", str(exe), str(src), "-ldl"], check=True, timeout=120)
    on_path = subprocess.run([str(exe), str(lib)], env={"LD_LIBRARY_PATH": libdir}, capture_output=True, text=True)
    assert on_path.returncode == 1 and "undefined symbol" in on_path.stdout, on_path.stdout
    preloaded = subprocess.run([str(exe), str(lib)], env={"LD_PRELOAD": str(libpython)}, capture_output=True,
                               text=True)
    assert preloaded.returncode == 0 and "loaded" in preloaded.stdout, preloaded.stdout
