#!/usr/bin/env bash
# Unpacks the libtorch that tch links into DEST (setup.sh: .deps/libtorch), from the PyPI wheels
# pinned with hashes in scripts/libtorch/: torch/include, and the shared libraries of the variant,
# flattened into DEST/lib (torch's libraries search $ORIGIN, so the nvidia-* libraries beside them
# are found without LD_LIBRARY_PATH). DEST/VARIANT records which one is there.
#   cpu   libtorch_cpu.so and what it links (~500 MB); libtorch.so is a link to it.
#   cuda  also libtorch_cuda.so, the real libtorch.so, and the CUDA libraries of cuda.txt (~4 GB
#         unpacked, ~2.9 GB of wheels). Works, and answers --device cuda with "0 CUDA devices",
#         on a machine without a GPU too.
# Usage: scripts/libtorch.sh cpu|cuda DEST [PYTHON]
set -euo pipefail
variant=$1 dest=$2 py=${3:-python3}
here=$(cd "$(dirname "$0")" && pwd)
case $variant in
  cpu) locks=(-r "$here/libtorch/cpu.txt") ;;
  cuda) locks=(-r "$here/libtorch/cpu.txt" -r "$here/libtorch/cuda.txt") ;;
  *) echo "libtorch.sh: unknown variant '$variant' (cpu or cuda)" >&2; exit 2 ;;
esac
wheels=$dest.wheels
rm -rf "$wheels" "$dest" && mkdir -p "$wheels" "$dest/lib"
"$py" -m pip download -q --no-deps --only-binary=:all: --require-hashes -d "$wheels" "${locks[@]}"
"$py" - "$variant" "$dest" "$wheels" <<'PYEOF'
import glob, os, shutil, sys, zipfile

variant, out, wheels = sys.argv[1:4]
# torch/lib: what libtorch_cpu.so needs; the CUDA variant adds libtorch_cuda.so, the libraries it
# links (c10_cuda, nvshmem) and the two torch opens lazily (cuda_linalg, caffe2_nvrtc).
torch_libs = {"libtorch_cpu.so", "libc10.so", "libgomp.so.1", "libshm.so"}
if variant == "cuda":
    torch_libs |= {"libtorch.so", "libtorch_cuda.so", "libc10_cuda.so", "libtorch_nvshmem.so",
                   "libtorch_cuda_linalg.so", "libcaffe2_nvrtc.so"}
# nvidia-*/lib: the CPU variant needs only the runtime and CUPTI; the CUDA one every library of its
# wheels but the ones nothing of torch's links or opens.
cpu_nvidia = {"libcudart.so.13", "libcupti.so.13"}
unused = ("libnvblas.", "libcufftw.", "libcusolverMg.", "libcufile_rdma.", "libcheckpoint.",
          "libnvperf_", "libpcsamplingutil.")

def wanted(name: str) -> str | None:
    base = os.path.basename(name)
    if name.startswith("torch/include/") and not name.endswith("/"):
        return os.path.join(out, name[len("torch/"):])
    if name.startswith("torch/lib/") and base in torch_libs:
        return os.path.join(out, "lib", base)
    if name.startswith("nvidia/") and "/lib/" in name and base.startswith("lib") and ".so" in base:
        keep = base in cpu_nvidia or (variant == "cuda" and not base.startswith(unused))
        return os.path.join(out, "lib", base) if keep else None
    return None

for whl in sorted(glob.glob(os.path.join(wheels, "*.whl"))):
    with zipfile.ZipFile(whl) as z:
        for name in z.namelist():
            dest = wanted(name)
            if dest is None:
                continue
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            with z.open(name) as src, open(dest, "wb") as dst:
                shutil.copyfileobj(src, dst)
PYEOF
# The CPU variant has no real libtorch.so (it would link libtorch_cuda.so): tch's -ltorch finds this.
[ "$variant" = cpu ] && ln -sfn libtorch_cpu.so "$dest/lib/libtorch.so"
echo "$variant" > "$dest/VARIANT"
rm -rf "$wheels"
