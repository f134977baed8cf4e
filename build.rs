// Build script: compiles `proto/granflow/v1/*.proto` with protox (a pure-Rust
// protobuf compiler, so no system `protoc` is needed) into
// - `$OUT_DIR/granflow.v1.rs`: prost-generated Rust types (doc comments from the .proto files);
// - `$OUT_DIR/granflow_v1_fds.bin`: the binary `FileDescriptorSet` (imports included,
//   `source_code_info` stripped) embedded in recordings as the protobuf schema.
//
// The proto directory is located through `CARGO_MANIFEST_DIR`, so this file can be
// `include!`d by another crate that has (a link to) the same `proto/` directory.

use std::env;
use std::fs;
use std::path::{Path, PathBuf};

/// Collects the `.proto` files under `dir`, as paths relative to `root`, sorted.
fn proto_files(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            proto_files(root, &path, out)?;
        } else if path.extension().is_some_and(|e| e == "proto") {
            let rel = path
                .strip_prefix(root)
                .expect("walked path lies under the root")
                .to_path_buf();
            out.push(rel);
        }
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = PathBuf::from(env::var("CARGO_MANIFEST_DIR")?);
    let proto_root = manifest_dir.join("proto");
    println!("cargo:rerun-if-changed={}", proto_root.display());
    println!("cargo:rerun-if-changed=build.rs");

    let mut files = Vec::new();
    proto_files(&proto_root, &proto_root.join("granflow"), &mut files)?;
    files.sort();
    if files.is_empty() {
        return Err(format!("no .proto files under {}", proto_root.display()).into());
    }
    for f in &files {
        println!("cargo:rerun-if-changed={}", proto_root.join(f).display());
    }

    // Compile with source info (prost-build turns the comments into doc comments) and with all
    // imports, as MCAP readers need every dependency inside the set.
    let fds = protox::Compiler::new([&proto_root])?
        .include_source_info(true)
        .include_imports(true)
        .open_files(&files)?
        .file_descriptor_set();

    let out_dir = PathBuf::from(env::var("OUT_DIR")?);

    // The embedded schema: same set without source info (smaller schema records).
    let mut stripped = fds.clone();
    for file in &mut stripped.file {
        file.source_code_info = None;
    }
    let bytes = protox::prost::Message::encode_to_vec(&stripped);
    fs::write(out_dir.join("granflow_v1_fds.bin"), bytes)?;

    prost_build::Config::new()
        .out_dir(&out_dir)
        .compile_fds(fds)?;
    Ok(())
}
