//! docs/architecture.md's dependency table is what the manifests declare: every crate's
//! dependencies on the workspace's other crates, normal and (in brackets) dev.

use std::collections::BTreeMap;

use covis_tests::repo_root;

/// The workspace crates each manifest depends on: (normal, dev), sorted.
type Deps = (Vec<String>, Vec<String>);

fn declared(folder: &str) -> (String, Deps) {
    let text = std::fs::read_to_string(repo_root().join(folder).join("Cargo.toml")).unwrap();
    let manifest: toml::Table = text.parse().unwrap();
    let name = manifest["package"]["name"].as_str().unwrap().to_owned();
    let ours = |section: &str| -> Vec<String> {
        let mut v: Vec<String> = manifest
            .get(section)
            .and_then(toml::Value::as_table)
            .map(|t| {
                t.keys()
                    .filter(|k| k.starts_with("covis"))
                    .cloned()
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    };
    (name, (ours("dependencies"), ours("dev-dependencies")))
}

/// The table's rows: crate name -> (normal, dev) as written.
fn documented() -> BTreeMap<String, Deps> {
    let doc = std::fs::read_to_string(repo_root().join("docs/architecture.md")).unwrap();
    let names = |cell: &str| -> Vec<String> {
        let mut v: Vec<String> = cell
            .split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_owned)
            .collect();
        v.sort();
        v
    };
    doc.lines()
        .skip_while(|l| !l.starts_with("| crate (folder) | depends on |"))
        .take_while(|l| l.starts_with('|'))
        .filter(|l| l.starts_with("| `covis"))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let (krate, deps) = (cells.get(1)?, cells.get(2)?);
            let name = krate.split('`').nth(1)?.to_owned();
            let (normal, dev) = deps.split_once('[').unwrap_or((deps, ""));
            let normal = if normal.trim() == "nothing" {
                Vec::new()
            } else {
                names(normal)
            };
            Some((name, (normal, names(dev))))
        })
        .collect()
}

#[test]
fn the_documented_dependency_table_is_what_the_manifests_declare() {
    let table = documented();
    let folders = [
        "tensor",
        "protocol",
        "cli",
        "inference",
        "contract",
        "sim-net",
        "daemon",
        "swarm",
        "tests",
        "fuzz",
    ];
    for folder in folders {
        let (name, deps) = declared(folder);
        assert_eq!(
            table.get(&name),
            Some(&deps),
            "docs/architecture.md's row for {name} ({folder}/Cargo.toml declares {deps:?})"
        );
    }
    assert_eq!(table.len(), folders.len(), "one row per crate: {table:?}");
}
