//! Every WGSL file under `shaders/` parses and validates with naga, without a GPU.
#[test]
fn every_embedded_shader_parses_and_validates() {
    assert!(
        !dpod_gpu::shaders::SHADERS.is_empty(),
        "no shaders were embedded: build.rs did not find shaders/"
    );
    let mut failures = Vec::new();
    for (path, source) in dpod_gpu::shaders::SHADERS {
        let module = match naga::front::wgsl::parse_str(source) {
            Ok(m) => m,
            Err(e) => {
                failures.push(format!("{path}: {}", e.emit_to_string(source)));
                continue;
            }
        };
        let mut validator = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default() | naga::valid::Capabilities::SUBGROUP,
        );
        if let Err(e) = validator.validate(&module) {
            failures.push(format!("{path}: {}", e.emit_to_string(source)));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn embedded_table_matches_the_files_on_disk() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shaders");
    for (path, source) in dpod_gpu::shaders::SHADERS {
        let on_disk = std::fs::read_to_string(root.join(path)).expect("embedded file exists");
        // Every line of the file that is not an #include stands in the embedded source.
        for line in on_disk
            .lines()
            .filter(|l| !l.trim().starts_with("#include"))
        {
            assert!(source.contains(line), "{path} is stale: {line:?} missing");
        }
        assert!(
            !source.contains("#include"),
            "{path}: include left unexpanded"
        );
    }
    assert!(dpod_gpu::shaders::source("gpu/selftest.wgsl").is_some());
    assert!(dpod_gpu::shaders::source("no/such.wgsl").is_none());
}
