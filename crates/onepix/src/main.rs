//! The `onepix` command-line tool.
fn main() {
    println!("onepix {}", env!("CARGO_PKG_VERSION"));
}
