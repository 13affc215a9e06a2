//! Gives the C ABI library its soname: `libterraspec_capi.so.3`, the IPC contract's major
//! version. Protocol v3 changed the structs C reads (the cell grew to 152 bytes, the stats
//! to 960), so a v2 planner binary must not load it; install it as `libterraspec_capi.so.3`
//! with the `libterraspec_capi.so` link beside it.

fn main() {
    println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libterraspec_capi.so.3");
}
