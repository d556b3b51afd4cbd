#!/usr/bin/env bash
# System packages the build needs: libclang (iceoryx2's POSIX layer generates bindings with
# bindgen at build time). Installs them with apt when missing and we are root.
set -euo pipefail
have_libclang() {
  ldconfig -p 2>/dev/null | grep -qE 'libclang(-[0-9]+)?\.so' && return 0
  ls /usr/lib/llvm-*/lib/libclang.so* >/dev/null 2>&1
}
if have_libclang; then
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
  echo "setup-system: installing libclang-dev (needed by iceoryx2's bindgen)" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libclang-dev >/dev/null
else
  echo "setup-system: libclang is missing; install it (Debian/Ubuntu: apt-get install libclang-dev)" >&2
  exit 1
fi
