#!/usr/bin/env bash
# A file of the GPU bundle in parts, for file transfers with a size limit: cut here, joined on the GPU host
# from parts that may come over in several transfers.
# usage:
#   bash parts.sh cut FILE DIR N     DIR/p00/part.00 ... DIR/pNN/part.NN (N files of similar size), DIR/NPARTS,
#                                    DIR/SHA256 (of FILE) and a copy of this script, DIR/parts.sh
#   bash parts.sh join DIR KEEP OUT  copies the parts found under DIR into KEEP (so parts of several transfers
#                                    add up there) and, once all NPARTS are there, writes their concatenation to
#                                    OUT if it matches SHA256
# join's exit status: 0 OUT written; 3 parts still missing (copy the others into DIR, run again); 1 broken
set -u
case ${1:-} in
  cut)
    file=$(realpath "$2") dir=$3 n=$4
    rm -rf "$dir" && mkdir -p "$dir" || exit 1
    (cd "$dir" && split -n "$n" -d -a 2 "$file" part.) || exit 1
    for f in "$dir"/part.*; do i=${f##*.}; mkdir -p "$dir/p$i" && mv "$f" "$dir/p$i/"; done
    sha256sum "$file" | cut -d' ' -f1 >"$dir/SHA256" && echo "$n" >"$dir/NPARTS" && cp "$0" "$dir/parts.sh" ;;
  join)
    dir=$2 keep=$3 out=$4
    mkdir -p "$keep" || exit 1
    cp "$dir/NPARTS" "$dir/SHA256" "$keep/" 2>/dev/null
    for f in "$dir"/p*/part.*; do [ -f "$f" ] && cp "$f" "$keep/"; done
    n=$(cat "$keep/NPARTS" 2>/dev/null || echo 0); have=$(ls "$keep"/part.* 2>/dev/null | wc -l)
    if [ "$n" -eq 0 ] || [ "$have" -lt "$n" ]; then
      echo "$(basename "$out"): $have of $n parts on this host; copy the others into $dir and run again"; exit 3
    fi
    cat "$keep"/part.* >"$out.part" || exit 1
    [ "$(sha256sum "$out.part" | cut -d' ' -f1)" = "$(cat "$keep/SHA256")" ] \
      || { rm -f "$out.part"; echo "$(basename "$out"): checksum mismatch"; exit 1; }
    mv "$out.part" "$out" ;;
  *) echo "usage: bash parts.sh cut FILE DIR N | join DIR KEEP OUT" >&2; exit 2 ;;
esac
