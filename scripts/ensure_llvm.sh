#!/usr/bin/env bash
# Make sure Dr.Jit's LLVM backend can load an LLVM >= 16.
# Dr.Jit 1.5 aborts ("LLVM ERROR: Cannot select ... fminimum") with LLVM 14/15.
# Prints the path of a suitable libLLVM on stdout; diagnostics go to stderr.
set -euo pipefail

find_llvm() {
    if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -f "$DRJIT_LIBLLVM_PATH" ]; then
        echo "$DRJIT_LIBLLVM_PATH"; return 0
    fi
    local d f v
    for d in /usr/lib/x86_64-linux-gnu /usr/lib/aarch64-linux-gnu /usr/lib64 /usr/lib /usr/local/lib; do
        for v in 21 20 19 18 17 16; do
            for f in "$d/libLLVM-$v.so" "$d/libLLVM.so.$v.1" "$d/libLLVM.so.$v" "$d/llvm-$v/lib/libLLVM.so"; do
                [ -f "$f" ] && { echo "$f"; return 0; }
            done
        done
    done
    return 1
}

if p=$(find_llvm); then echo "$p"; exit 0; fi

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "ensure_llvm: no LLVM >= 16 found; installing Debian's libllvm19" >&2
    apt-get update -qq >&2 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >&2 \
        || echo "ensure_llvm: 'apt-get install libllvm19' failed" >&2
    if p=$(find_llvm); then echo "$p"; exit 0; fi
fi

echo "ensure_llvm: Dr.Jit needs LLVM >= 16 (LLVM 14/15 abort): install it (Debian: 'apt-get install libllvm19') or set DRJIT_LIBLLVM_PATH to a libLLVM.so >= 16" >&2
exit 1
