#!/usr/bin/env bash
# Restore the files that data/archive/INDEX.tsv keeps in main's history (device harvests, compilation caches) to
# their git-ignored destinations, checking each sha256. A destination that already has the right content is kept.
# Usage (here, in a fresh checkout): bash benchmarks/device/restore_archive.sh
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
status=0
while IFS=$'\t' read -r commit path dest sha what; do
  case $commit in ''|'#'*) continue ;; esac
  if [ -f "$dest" ] && [ "$(sha256sum "$dest" | cut -d' ' -f1)" = "$sha" ]; then echo "kept      $dest"; continue; fi
  mkdir -p "$(dirname "$dest")"
  if ! git cat-file -e "$commit:$path" 2>/dev/null; then echo "MISSING   $commit:$path (history without that commit?)" >&2; status=1; continue; fi
  git show "$commit:$path" > "$dest.part"
  if [ "$(sha256sum "$dest.part" | cut -d' ' -f1)" != "$sha" ]; then
    echo "BAD SHA   $commit:$path" >&2; rm -f "$dest.part"; status=1; continue
  fi
  mv "$dest.part" "$dest"; echo "restored  $dest ($(stat -c %s "$dest") bytes: $what)"
done < data/archive/INDEX.tsv
exit $status
