//! What `load_model_file` refuses before reading: anything that is not a regular file (a
//! device like `/dev/zero` would be read forever), a file over `MAX_MODEL_BYTES`, a missing file;
//! and it loads the shipped model.

use tactile_daemon::control::{MAX_MODEL_BYTES, load_model_file};

#[test]
fn only_regular_files_of_a_models_size_are_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (path, why) in [
        (std::path::PathBuf::from("/dev/zero"), "not a regular file"),
        (dir.path().to_path_buf(), "not a regular file"),
        (dir.path().join("missing.safetensors"), "cannot read"),
    ] {
        let err = load_model_file(&path, None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains(why), "{}: {err}", path.display());
    }
    // Sparse: the size is checked before a byte is read.
    let big = dir.path().join("big.safetensors");
    std::fs::File::create(&big)
        .and_then(|f| f.set_len(MAX_MODEL_BYTES + 1))
        .expect("sparse file");
    let err = load_model_file(&big, None)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("more than a model"), "{err}");

    let shipped =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default.safetensors");
    assert!(load_model_file(&shipped, None).is_ok());
}
