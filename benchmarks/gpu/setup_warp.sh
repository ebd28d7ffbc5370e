#!/usr/bin/env bash
# GPU node side of pack_warp.sh: collects the carried folders (.warpA in one job, .warpB in the
# next, ...; /tmp survives between consecutive jobs on the node) and, once every file that
# .warpA/warp_parts lists is there, unpacks warp into the site folder, checks warp.so's sha256
# and puts it on PYTHONPATH (then `PouringEnv(..., impl="warp")` and `bench_sim.py --impl warp`
# can run).
# Usage: source benchmarks/gpu/setup_warp.sh   (after benchmarks/gpu/setup.sh; WARP_STAGE and
# WARP_SITE override /tmp/warp and /tmp/site_warp)
stage=${WARP_STAGE:-/tmp/warp}
site=${WARP_SITE:-/tmp/site_warp}
mkdir -p "$stage"
for d in .warp[A-Z]; do [ -d "$d" ] && cp "$d"/* "$stage"/; done
if [ -f "$stage/site_ok" ]; then
  export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH}
elif [ -f "$stage/warp_parts" ]; then
  missing=$(while read -r folder name; do
    [ -f "$stage/$name" ] || echo "$folder"
  done < "$stage/warp_parts" | head -n 1)
  if [ -n "$missing" ]; then
    echo "setup_warp.sh: part(s) collected; carry $missing in the next job" >&2
  else
    mkdir -p "$site" && tar -xJf "$stage/warp_rest.tar.xz" -C "$site" \
      && awk '$2 ~ /^warp\.so\.xz\.part/ {print $2}' "$stage/warp_parts" \
        | (cd "$stage" && xargs cat) | xz -d > "$site/warp/bin/warp.so"
    if [ "$(sha256sum "$site/warp/bin/warp.so" | cut -d' ' -f1)" = "$(cat "$stage/warp_so.sha256")" ]; then
      touch "$stage/site_ok"
      export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH}
      echo "setup_warp.sh: warp installed in $site"
    else
      echo "setup_warp.sh: warp.so checksum mismatch; parts missing or damaged" >&2
    fi
  fi
else
  echo "setup_warp.sh: no .warpA/warp_parts collected yet; carry .warpA first" >&2
fi
