//! Debian's `libshaderc_combined.a` lacks glslang and SPIRV-Tools. This crate exists only to
//! add those static libraries (from `glslang-dev` and `spirv-tools`) to the link of vksplat's
//! build script, which uses shaderc. Override the search path with GLSLANG_LIB_DIR.
fn main() {
    println!("cargo:rerun-if-env-changed=GLSLANG_LIB_DIR");
    let dir = std::env::var("GLSLANG_LIB_DIR").unwrap_or_else(|_| "/usr/lib/x86_64-linux-gnu".into());
    println!("cargo:rustc-link-search=native={dir}");
    for lib in [
        "glslang",
        "MachineIndependent",
        "GenericCodeGen",
        "OSDependent",
        "OGLCompiler",
        "SPIRV",
        "SPIRV-Tools-opt",
        "SPIRV-Tools",
        "glslang-default-resource-limits",
    ] {
        println!("cargo:rustc-link-lib=static={lib}");
    }
    println!("cargo:rustc-link-lib=dylib=stdc++");
}
