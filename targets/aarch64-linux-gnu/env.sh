# shellcheck shell=bash
# Sourced by scripts/build-target for aarch64: cross-build from x86_64 Debian 12 against the
# arm64 sysroot made by scripts/make-arm64-sysroot ($SEER_VAR_ARM64_SYSROOT, default
# /var/cache/seer-var/arm64-sysroot) with Debian's GNU cross toolchain
# (gcc-aarch64-linux-gnu, g++-aarch64-linux-gnu). Multiarch arm64 -dev packages are NOT used:
# Debian 12's libopencv-dev:arm64 replaces the amd64 one.
SEER_VAR_ARM64_SYSROOT="${SEER_VAR_ARM64_SYSROOT:-/var/cache/seer-var/arm64-sysroot}"
export SEER_VAR_ARM64_SYSROOT
_sysroot="$SEER_VAR_ARM64_SYSROOT"
_here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
_multiarch=aarch64-linux-gnu

export CARGO_BUILD_TARGET=aarch64-unknown-linux-gnu
# Own target folder: the heavy cross build never holds the shared target/ lock.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/cache/seer-var/target-aarch64}"

# Linking: the cross gcc driver, told to take crt files, libc and every library from the
# sysroot (its lib*.so symlinks were made relative by make-arm64-sysroot).
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C link-arg=--sysroot=$_sysroot"
# `cargo run/test --target aarch64-unknown-linux-gnu` runs the result under qemu.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $_sysroot"

# C/C++ built by the cc crate (opencv's wrapper, aws-lc, freetype): cross compilers, sysroot
# headers.
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export CXX_aarch64_unknown_linux_gnu=aarch64-linux-gnu-g++
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CFLAGS_aarch64_unknown_linux_gnu="--sysroot=$_sysroot"
export CXXFLAGS_aarch64_unknown_linux_gnu="--sysroot=$_sysroot"

# pkg-config (opencv4, fontconfig, freetype2) answers from the sysroot only, with the sysroot
# prefixed to every -I/-L it prints.
export PKG_CONFIG_ALLOW_CROSS=1
unset PKG_CONFIG_PATH
export PKG_CONFIG_LIBDIR="$_sysroot/usr/lib/$_multiarch/pkgconfig:$_sysroot/usr/share/pkgconfig"
export PKG_CONFIG_SYSROOT_DIR="$_sysroot"

# OpenCV: found by pkg-config (opencv4.pc) only — no cmake probe, which would find the host's.
export OPENCV_DISABLE_PROBES=cmake,vcpkg_cmake,vcpkg
# The binding generator (libclang) must parse the arm64 headers: CLANG_PATH makes clang-sys ask
# the wrapper (clang --target=aarch64-linux-gnu --sysroot=...) for the system include folders,
# and OPENCV_CLANG_ARGS puts libclang itself on the target.
export CLANG_PATH="$_here/clang"
export OPENCV_CLANG_ARGS="--target=$_multiarch --sysroot=$_sysroot"
# bindgen (other -sys crates, if any regenerate bindings) alike.
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--target=$_multiarch --sysroot=$_sysroot"
unset _sysroot _here _multiarch
