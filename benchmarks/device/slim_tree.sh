#!/usr/bin/env bash
# Take the tracked files that `s24_call_train_all.sh` does not read out of the working tree for one device call (the
# carry counts the tree: 38 MiB of its 64 in session 24, and the 13 training archives are 33 MiB more):
# experiments/results (the committed evaluations; the call writes its own) and the v1 and pilot test sets (the call
# plans v2). Nothing is lost: they are tracked, so `bash benchmarks/device/slim_tree.sh restore` (git checkout) brings
# them back. Only tracked files are removed, so a run writing new results under experiments/results meanwhile keeps
# them (session 24's first version removed the folders and a CHOMP run's first 480 records with them). Refuses to
# run with staged changes, so that a commit cannot record the deletion by accident.
set -eu
cd "$(git rev-parse --show-toplevel)"
paths="experiments/results data/testsets/v1 data/testsets/pilot"
if [ "${1:-}" = restore ]; then git checkout -- $paths; echo "restored: $paths"; exit 0; fi
git diff --cached --quiet || { echo "slim_tree: staged changes present; commit or unstage them first" >&2; exit 1; }
# tracked files only: an untracked file under these paths (a run writing its results there) stays
git ls-files -z -- $paths | xargs -0 rm -f
tracked=$(git ls-files -z | xargs -0 stat -c %s 2>/dev/null | awk '{s += $1} END {print s}')
echo "left out $paths: the tree is now $(( tracked / 1048576 )) MiB (restore: bash benchmarks/device/slim_tree.sh restore)"
