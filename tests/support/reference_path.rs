// Included (with `include!`) by every test and benchmark that reads the
// reference vectors: one rule for where they are.

/// Path of a reference file: `../shared/reference/NAME` when the shared
/// folder is beside the checkout (CI, developers), else the copy under
/// `tests/data/reference/` (a clone on its own).
#[allow(dead_code)]
fn reference_path(name: &str) -> std::path::PathBuf {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let shared = root.join("../shared/reference").join(name);
    if shared.exists() {
        shared
    } else {
        root.join("tests/data/reference").join(name)
    }
}
