"""Runs the examples of the irl package's docstrings (`pydoc irl.*`) with
doctest and the Python snippets of the docs (```python blocks of docs/*.md,
README.md, python/README.md) as written, in the current directory, against
the server of $IRL_SERVER; run by tests/tests/python_docs.rs, which starts
that server, a worker, the AirSim stand-in on AirSim's port and writes the
files the snippets read:

    python doc_examples.py REPO_ROOT

It also fails on a docstring that shows code doctest would not run (an
indented `import` line, or `name = call(`, with no `>>>`), so an example cannot slip back into
prose where nothing checks it. Prints what ran; exits non-zero on a failure.
"""

import doctest
import importlib
import inspect
import pkgutil
import re
import sys
import time
import traceback
from pathlib import Path

import irl

# Generated gRPC stubs: not ours to document.
SKIP = ("irl.v1",)
# An indented line of code in prose (an import, or names assigned a call's
# result): what doctest would not run.
UNRUN_CODE = re.compile(r"^\s+(import \w|from [\w.]+ import |[\w.]+(, [\w.]+)* = \[?[\w.]+\()", re.MULTILINE)
FENCE = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def modules():
    names = ["irl"] + [m.name for m in pkgutil.walk_packages(irl.__path__, "irl.")]
    return [importlib.import_module(n) for n in sorted(names) if not n.startswith(SKIP)]


def docstrings(module):
    """(where, text) of the module's docstring and those of what it defines."""
    yield module.__name__, module.__doc__ or ""
    for name, value in vars(module).items():
        if getattr(value, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(value) or inspect.isfunction(value):
            yield f"{module.__name__}.{name}", value.__doc__ or ""
            for attr, member in vars(value).items() if inspect.isclass(value) else ():
                if inspect.isfunction(member) or isinstance(member, (staticmethod, property)):
                    yield f"{module.__name__}.{name}.{attr}", inspect.getdoc(member) or ""


def run_doctests() -> int:
    failed = 0
    for module in modules():
        for where, text in docstrings(module):
            prose = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith((">>>", "...")))
            if UNRUN_CODE.search(prose):
                print(f"FAIL {where}: its docstring shows code that doctest does not run (write it as >>> lines)")
                failed += 1
        flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE | doctest.REPORT_ONLY_FIRST_FAILURE
        started = time.monotonic()
        result = doctest.testmod(module, optionflags=flags, report=True)
        print(f"doctest {module.__name__}: {result.attempted} examples, {result.failed} failed ({time.monotonic() - started:.1f} s)")
        failed += result.failed
    return failed


def run_markdown(root: Path) -> int:
    pages = sorted((root / "docs").glob("*.md")) + [root / "README.md", root / "python" / "README.md"]
    failed = 0
    for page in pages:
        for k, block in enumerate(FENCE.findall(page.read_text())):
            where = f"{page.relative_to(root)} python block {k + 1}"
            try:
                exec(compile(block, where, "exec"), {"__name__": "__main__"})
                print(f"ran {where}")
            except Exception:
                print(f"FAIL {where}:\n{traceback.format_exc()}")
                failed += 1
    return failed


if __name__ == "__main__":
    failures = run_doctests() + run_markdown(Path(sys.argv[1]))
    print(f"{failures} failures")
    sys.exit(1 if failures else 0)
