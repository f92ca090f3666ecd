"""Run every benchmark in this folder, one after another, and write their tables into one file,
`benchmarks/latest.md` (also printed). Run: `make bench`."""

import contextlib
import io
import platform
import runpy
import sys
import time
from pathlib import Path

here = Path(__file__).parent
sys.path.insert(0, str(here))
parts = [f"# jaxflutter benchmarks — {time.strftime('%Y-%m-%d')}, {platform.machine()}, "
         f"{platform.python_version()}\n"]
for script in sorted(here.glob("bench_*.py")):
    buffer = io.StringIO()

    class Tee(io.TextIOBase):
        def write(self, text):
            sys.__stdout__.write(text)
            return buffer.write(text)

    print(f"\n## {script.stem}\n", flush=True)
    saved = sys.argv
    sys.argv = [str(script)]
    try:
        with contextlib.redirect_stdout(Tee()):
            runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = saved
    parts.append(f"## {script.stem}\n\n```\n{buffer.getvalue().strip()}\n```\n")
(here / "latest.md").write_text("\n".join(parts))
print(f"\nwrote {here / 'latest.md'}")
