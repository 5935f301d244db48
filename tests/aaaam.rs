//! The AAAAM database: the shipped file is what `facetrack db build` makes, and damage is refused.
use facetrack::aaaam::{AaaamConfig, Database, EMBEDDED_DB, default_states};
use facetrack::model;

#[test]
fn embedded_database_matches_a_rebuild() {
    let m = model::embedded().unwrap();
    let db = Database::build(&m, &default_states(), &AaaamConfig::default(), 2).unwrap();
    assert_eq!(db.entries.len(), 15);
    assert!(
        db.entries.iter().all(|e| e.points.len() > 100),
        "too few AAAAM landmarks"
    );
    assert!(
        db.encode() == EMBEDDED_DB,
        "src/aaaam/default.ftdb is stale: run `facetrack db build --out src/aaaam/default.ftdb`"
    );
}

#[test]
fn damaged_databases_are_refused_with_the_file_named() {
    let m = model::embedded().unwrap();
    let mut bad = EMBEDDED_DB.to_vec();
    bad[100] ^= 1;
    let e = Database::decode(&bad, "x.ftdb", &m)
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.ftdb") && e.contains("checksum"), "{e}");
    let e = Database::decode(b"not a database at all", "y.ftdb", &m)
        .unwrap_err()
        .to_string();
    assert!(e.contains("y.ftdb") && e.contains("magic"), "{e}");
    let db = Database::embedded(&m).unwrap();
    // The lookup's parameter distance: a frontal rotation finds the frontal entry.
    let e = db.nearest(model::FRONTAL).unwrap().euler;
    assert_eq!((e.yaw, e.pitch), (0.0, 0.0));
}
