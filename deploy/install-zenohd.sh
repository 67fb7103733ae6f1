#!/usr/bin/env bash
# Build zenohd and its REST plugin from crates.io, at the zenoh version bgbg
# uses (Cargo.lock), with this machine's toolchain (zenohd only loads plugins
# built by the same rustc and zenoh version).
#   deploy/install-zenohd.sh [PREFIX]        # default PREFIX: ./zenohd
# then, from the repository root:
#   PREFIX/bin/zenohd -c deploy/zenohd.json5 --plugin-search-dir PREFIX/lib
# Takes about 15 CPU-minutes. Prebuilt zenohd packages from the zenoh project
# ship the plugin too; use those where you can.
set -euo pipefail
cd "$(dirname "$0")/.."
prefix=$(realpath -m "${1:-zenohd}")
version=$(awk '/^name = "zenoh"$/ { getline; gsub(/[^0-9.]/, ""); print; exit }' Cargo.lock)
: "${version:?no zenoh version in Cargo.lock}"
echo "zenohd and zenoh-plugin-rest $version into $prefix"
cargo install --locked --root "$prefix" "zenohd@$version"

# The plugin is a library (cdylib), which cargo install does not build:
# fetch its source through a throwaway manifest and build it in place.
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/fetch/src"
cat >"$work/fetch/Cargo.toml" <<EOF
[package]
name = "fetch-zenoh-plugin-rest"
version = "0.0.0"
edition = "2021"
[dependencies]
zenoh-plugin-rest = "=$version"
EOF
touch "$work/fetch/src/lib.rs"
cargo fetch --manifest-path "$work/fetch/Cargo.toml"
src=$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/"zenoh-plugin-rest-$version" | head -n 1)
target=${CARGO_TARGET_DIR:-$work/target}
cargo build --release --locked --manifest-path "$src/Cargo.toml" --target-dir "$target"
mkdir -p "$prefix/lib"
for lib in "$target"/release/libzenoh_plugin_rest.{so,dylib}; do
    if [ -e "$lib" ]; then cp "$lib" "$prefix/lib/"; fi
done
echo "done: $prefix/bin/zenohd -c deploy/zenohd.json5 --plugin-search-dir $prefix/lib"
