# Source me: puts the project venv (torch==2.11.0, the libtorch tch 0.24 links) first on PATH.
# torch-sys finds libtorch by running `python` from the venv when LIBTORCH_USE_PYTORCH=1.
_spotlight_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="$_spotlight_root/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1
# Binaries get an rpath to torch/lib at link time; this covers tools run outside cargo too.
_torch_lib="$VIRTUAL_ENV/lib/python3.11/site-packages/torch/lib"
[ -d "$_torch_lib" ] || _torch_lib="$(ls -d "$VIRTUAL_ENV"/lib/python3*/site-packages/torch/lib 2>/dev/null | head -n1)"
export LD_LIBRARY_PATH="${_torch_lib}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
# libtorch's OpenMP pool and rayon share 2 cores in CI; keep them from oversubscribing.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(nproc)}"
unset _spotlight_root _torch_lib
