//! Bake libtorch's directory into this crate's test binaries as an rpath, so that
//! nobody has to set LD_LIBRARY_PATH (torch-sys reports it through `links = "tch"`).
fn main() {
    if let Some(dir) = std::env::var_os("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}
