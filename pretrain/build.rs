// Shared build script for every package that links libtorch through tch (rust-crates.md §6).
// Without `--no-as-needed` the linker drops libtorch_cuda.so (no symbol is referenced directly),
// so `Cuda::is_available()` is false on a GPU machine. The rpath lets binaries and test executables
// run here without LD_LIBRARY_PATH; on another machine LD_LIBRARY_PATH to its torch/lib still wins.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
    println!("cargo:rustc-link-arg=-ltorch");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        println!("cargo:rustc-link-search=native={lib}");
    }
}
