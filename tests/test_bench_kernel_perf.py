"""bench.kernel_perf's mapping of sampled addresses onto the kernels' functions, and its
reading of numba's mangled names (the perf run itself is the bench's, not a test's)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from bench.kernel_perf import attribute, function_table, qualified_name


def test_a_numba_symbol_reads_as_its_module_path():
    symbol = ("_ZN5mrmap7mapping8register5apply11_plan_applyB3v65B52c8tJTIeFIjxB2IKSgI4Crv"
              "QCk0Z4yRYcWqCQhqcRsCJNAA_3d_3dE5ArrayIyLi2E1C7mutable7alignedE")
    assert qualified_name(symbol) == "mrmap.mapping.register.apply._plan_apply"
    assert qualified_name("cfunc.x") == "cfunc.x"


def test_addresses_fall_to_the_function_and_library_that_hold_them():
    libs = [{"name": "a", "base": 1000, "functions": [(0, 16, "f"), (16, 32, "g")]},
            {"name": "b", "base": 5000, "functions": [(8, 8, "h")]}]
    hits = attribute([1000, 1015, 1016, 1047, 1048, 5008, 5015, 5016, 42], libs)
    assert hits == {("a", "f", 0): 1, ("a", "f", 15): 1, ("a", "g", 16): 1,
                    ("a", "g", 47): 1, ("b", "h", 8): 1, ("b", "h", 15): 1}
    # 1048 is past a's last function, 5016 past h, 42 before both: not in a kernel


@pytest.mark.skipif(shutil.which("nm") is None or shutil.which("cc") is None,
                    reason="needs nm and a C compiler")
def test_the_function_table_lists_an_objects_functions_by_offset(tmp_path):
    src = tmp_path / "k.c"
    src.write_text("int one(int x) { return x + 1; }\nint two(int x) { return 2 * x; }\n")
    obj = tmp_path / "k.o"
    subprocess.run(["cc", "-c", "-O1", str(src), "-o", str(obj)], check=True)
    table = function_table(obj)
    offsets = [off for off, _size, _name in table]
    assert offsets == sorted(offsets)
    assert {name for _o, _s, name in table} == {"one", "two"}
    assert all(size > 0 for _o, size, _n in table)
