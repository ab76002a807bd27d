//! Test regions, training tuples and evaluation sets (build, save, load).

use std::path::PathBuf;

use radarloc_datasets::{
    DatasetError, EvalSetConfig, EvaluationSet, Reading, Sensor, TaggedTimestamp, TestRegions,
    TimeUnit, TrainingTuples, TupleConfig,
};

fn reading(i: usize, x: f64, y: f64) -> Reading {
    let t = TaggedTimestamp {
        value: 1_566_279_795_000_000_000 + i as i64 * 250_000_000,
        unit: TimeUnit::Nanoseconds,
    };
    Reading {
        sensor: Sensor::Radar,
        timestamp: t,
        pose_timestamp: t,
        x,
        y,
        path: PathBuf::from(format!("/data/Sejong01/polar/{}.png", t.value)),
        sequence_dir: PathBuf::from("/data/Sejong01"),
        azimuths: None,
    }
}

#[test]
fn published_regions_split_inside_and_outside() {
    let sejong = TestRegions::sejong();
    assert_eq!(sejong.regions.len(), 4);
    let inside = reading(0, 345_090.074_3 + 499.0, 4_037_591.323);
    let edge = reading(1, 345_090.074_3 + 500.0, 4_037_591.323);
    let far = reading(2, 347_000.0, 4_040_000.0);
    let inside_last = reading(3, 349_252.030_8, 4_044_800.71 - 10.0);
    let (train, test) = sejong.split(&[
        inside.clone(),
        edge.clone(),
        far.clone(),
        inside_last.clone(),
    ]);
    assert_eq!(test, vec![inside, inside_last]);
    assert_eq!(train, vec![edge, far]);

    let rc = TestRegions::robotcar();
    assert!(rc.contains(5_735_237.358209 + 150.0, 620_543.094379));
    assert!(!rc.contains(5_735_237.358209 + 250.0, 620_543.094379 + 250.0));
    assert!(rc.regions.iter().all(|c| c.radius == 200.0));
}

#[test]
fn regions_from_a_config_are_validated() -> anyhow::Result<()> {
    let r: TestRegions =
        serde_json::from_str(r#"{"regions": [{"x": 10.0, "y": 20.0, "radius": 5.0}]}"#)?;
    r.validate()?;
    assert!(r.contains(12.0, 22.0) && !r.contains(20.0, 20.0));
    assert!(serde_json::from_str::<TestRegions>(r#"{"regions": [], "radius": 3}"#).is_err());
    let bad: TestRegions =
        serde_json::from_str(r#"{"regions": [{"x": 10.0, "y": 20.0, "radius": -5.0}]}"#)?;
    assert!(matches!(
        bad.validate(),
        Err(DatasetError::InvalidConfig {
            field: "regions",
            ..
        })
    ));
    Ok(())
}

/// Readings on a line every 2.5 m: 0, 2.5, 5, 7.5, ..., plus one far away.
fn line_readings() -> Vec<Reading> {
    let mut r: Vec<Reading> = (0..12)
        .map(|i| reading(i, 345_000.0 + 2.5 * i as f64, 4_037_000.0))
        .collect();
    r.push(reading(12, 346_000.0, 4_038_000.0));
    r
}

#[test]
fn tuples_list_positives_within_5m_and_non_negatives_within_20m() -> anyhow::Result<()> {
    let readings = line_readings();
    let t = TrainingTuples::build(&readings, TupleConfig::default())?;
    assert_eq!(t.tuples.len(), 13);
    // Reading 0: positives at 2.5 and 5.0 m (inclusive); non-negatives 0..=8 (20 m), itself included.
    assert_eq!(t.tuples[0].positives, vec![1, 2]);
    assert_eq!(t.tuples[0].non_negatives, (0..=8).collect::<Vec<u32>>());
    assert_eq!(t.tuples[5].positives, vec![3, 4, 6, 7]);
    assert_eq!(t.tuples[12].positives, Vec::<u32>::new());
    assert_eq!(t.tuples[12].non_negatives, vec![12]);
    Ok(())
}

#[test]
fn tuples_round_trip_and_reject_other_params_and_versions() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let path = tmp.path().join("sub/train_tuples.json");
    let t = TrainingTuples::build(&line_readings(), TupleConfig::default())?;
    t.save(&path)?;
    let back = TrainingTuples::load(&path, &TupleConfig::default())?;
    assert_eq!(back, t);

    let other = TupleConfig {
        positive_radius_m: 10.0,
        ..Default::default()
    };
    let err = TrainingTuples::load(&path, &other).unwrap_err();
    assert!(
        matches!(&err, DatasetError::ParamsMismatch { path: p, .. } if *p == path),
        "{err}"
    );

    let current = format!("\"version\": {}", TrainingTuples::VERSION);
    let text = std::fs::read_to_string(&path)?.replacen(&current, "\"version\": 7", 1);
    std::fs::write(&path, text)?;
    let err = TrainingTuples::load(&path, &TupleConfig::default()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::VersionMismatch { expected, found, .. }
            if *expected == TrainingTuples::VERSION && found == "7"),
        "{err}"
    );

    // An evaluation set file is not a tuples file.
    let eval = EvaluationSet::build(
        "sejong",
        &line_readings(),
        &line_readings(),
        EvalSetConfig::default(),
    )?;
    eval.save(&path)?;
    assert!(matches!(
        TrainingTuples::load(&path, &TupleConfig::default()),
        Err(DatasetError::WrongFileKind { .. })
    ));

    std::fs::write(&path, "{ not json")?;
    assert!(matches!(
        TrainingTuples::load(&path, &TupleConfig::default()),
        Err(DatasetError::Json { .. })
    ));
    assert!(matches!(
        TupleConfig {
            positive_radius_m: 30.0,
            non_negative_radius_m: 20.0
        }
        .validate(),
        Err(DatasetError::InvalidConfig {
            field: "non_negative_radius_m",
            ..
        })
    ));
    Ok(())
}

#[test]
fn evaluation_set_drops_queries_without_a_map_reading_within_20m() -> anyhow::Result<()> {
    let map: Vec<Reading> = (0..4).map(|i| reading(i, 100.0 * i as f64, 0.0)).collect();
    let query = vec![
        reading(10, 0.0, 20.0),   // exactly 20 m from map 0: kept
        reading(11, 50.0, 30.0),  // 58 m from the nearest: dropped
        reading(12, 310.0, 0.0),  // 10 m from map 3: kept
        reading(13, 150.0, 19.0), // 51 m: dropped
    ];
    let set = EvaluationSet::build("kaist", &map, &query, EvalSetConfig::default())?;
    assert_eq!(set.name, "kaist");
    assert_eq!(set.map.len(), 4);
    assert_eq!(set.query, vec![query[0].clone(), query[2].clone()]);
    assert_eq!(set.dropped_queries, 2);

    let tmp = tempfile::tempdir()?;
    let path = tmp.path().join("kaist.json");
    set.save(&path)?;
    assert_eq!(EvaluationSet::load(&path, &EvalSetConfig::default())?, set);
    let err = EvaluationSet::load(
        &path,
        &EvalSetConfig {
            query_map_radius_m: 25.0,
        },
    )
    .unwrap_err();
    assert!(matches!(err, DatasetError::ParamsMismatch { .. }), "{err}");
    Ok(())
}
