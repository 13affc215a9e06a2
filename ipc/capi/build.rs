//! Gives the C ABI library its soname: `libterraspec_capi.so.2`, the IPC contract's major
//! version. Protocol v2 changed the structs C reads (a v1 planner binary must not load it);
//! install it as `libterraspec_capi.so.2` with the `libterraspec_capi.so` link beside it.

fn main() {
    println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libterraspec_capi.so.2");
}
