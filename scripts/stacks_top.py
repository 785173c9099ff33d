"""Sum py-spy's raw (collapsed) stacks by function: self and inclusive share.

    python scripts/stacks_top.py /tmp/prof/py-spy-leader.txt [--top 30]
"""

import argparse
import collections
import re

ap = argparse.ArgumentParser()
ap.add_argument("file")
ap.add_argument("--top", type=int, default=30)
args = ap.parse_args()
own, incl, total = collections.Counter(), collections.Counter(), 0
for line in open(args.file):
    stack, _, count = line.rstrip().rpartition(" ")
    if not count.isdigit():
        continue
    n = int(count)
    total += n
    frames = [re.sub(r" \((.*?):\d+\)", r" (\1)", f) for f in stack.split(";")]
    own[frames[-1]] += n
    for f in set(frames):
        incl[f] += n
print(f"{total} samples")
print("self:")
for f, n in own.most_common(args.top):
    print(f"  {100 * n / total:5.1f}%  {f}")
print("inclusive:")
for f, n in incl.most_common(args.top):
    print(f"  {100 * n / total:5.1f}%  {f}")
