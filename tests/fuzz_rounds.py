"""``make fuzz``: the parser fuzzers of tests/test_fuzz_parsers.py in rounds of fresh random
examples until a time budget is spent (``FUZZ_SECONDS``, default 600; ``FUZZ_EXAMPLES`` per
test and round, default 1000), then the number of examples each test tried. Exit status 1 as
soon as a round fails (hypothesis prints the falsifying example and keeps it in .hypothesis/).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    budget = float(os.environ.get("FUZZ_SECONDS", "600"))
    env = {**os.environ, "HYPOTHESIS_PROFILE": "fuzz"}
    env.setdefault("FUZZ_EXAMPLES", "1000")
    args = [sys.executable, "-m", "pytest", str(HERE / "test_fuzz_parsers.py"), "-q"]
    args += ["-p", "no:cacheprovider", "--hypothesis-show-statistics"]
    tried: Counter[str] = Counter()
    start, rounds = time.monotonic(), 0
    while time.monotonic() - start < budget:
        proc = subprocess.run(args, env=env, capture_output=True, text=True, cwd=HERE.parent)
        rounds += 1
        test = None
        for line in proc.stdout.splitlines():
            if m := re.match(r"tests/test_fuzz_parsers\.py::(\w+):", line):
                test = m.group(1)
            elif test and (m := re.search(r"(\d+) passing, (\d+) failing", line)):
                tried[test] += int(m.group(1)) + int(m.group(2))
        if proc.returncode != 0:
            print(proc.stdout[-20000:], proc.stderr[-5000:], sep="\n")
            print(f"make fuzz: round {rounds} FAILED")
            return 1
        print(f"round {rounds}: {time.monotonic() - start:.0f} s", flush=True)
    print(f"make fuzz: {rounds} rounds in {time.monotonic() - start:.0f} s, no failure")
    for test, n in sorted(tried.items()):
        print(f"  {test:40s} {n:8,d} examples")
    print(f"  {'total':40s} {sum(tried.values()):8,d} examples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
