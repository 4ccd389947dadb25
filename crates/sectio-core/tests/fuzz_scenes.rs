//! Hostile scenes: the shipped scenes, mutated (types, ranges, NaN and infinities, values
//! past f32, sizes, unknown and missing keys, blades, actions, pins, broken syntax), must
//! each either run to a finite, complete result or fail with an error that names a field
//! and a position. Never a panic, never an abort.
//!
//! `cargo test` runs 2,000 cases (about 10 s). For a longer hunt:
//! `SECTIO_FUZZ_CASES=100000 cargo test --release -p sectio-core --test fuzz_scenes`.
//! A case that fails is kept as a named regression test in `issue_10_input.rs`.

use std::path::Path;

use proptest::prelude::*;
use sectio_core::scene::Scene;

const SCENES: [&str; 4] = [
    include_str!("../../../scenes/default.toml"),
    include_str!("../../../scenes/paper-rigid.toml"),
    include_str!("../../../scenes/paper-soft.toml"),
    include_str!("../../../scenes/paper-very-soft.toml"),
];

/// The largest lattice a case simulates (bigger ones are only parsed and checked).
const RUN_PARTICLES: usize = 4_000;
/// Enough for the shipped strokes (one Δs every 5 steps) to cut into the body.
const RUN_STEPS: usize = 60;

/// Values to put where another was.
fn hostile_value() -> impl Strategy<Value = toml::Value> {
    use toml::Value as V;
    prop_oneof![
        prop::sample::select(vec![
            0.0,
            -0.0,
            -1.0,
            1e-30,
            1e-45,
            1e30,
            1e39,
            1e300,
            -1e300,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.5,
            3.0,
            0.025,
            1e-3,
            1e6,
        ])
        .prop_map(V::Float),
        prop::sample::select(vec![0i64, -1, 1, 2, 3, 1025, i64::MAX, i64::MIN, 1 << 40])
            .prop_map(V::Integer),
        prop::sample::select(vec![
            "",
            "x",
            "soft",
            "rigid",
            "above-diagonal",
            "left",
            "gpu"
        ])
        .prop_map(|s| V::String(s.into())),
        any::<bool>().prop_map(V::Boolean),
        Just(V::Array(vec![])),
        Just(V::Array(vec![V::Float(1.0), V::Float(2.0)])),
        Just(V::Array(vec![V::Float(1e39), V::Float(0.0), V::Float(0.0)])),
        Just(V::Array(vec![
            V::Float(f64::NAN),
            V::Float(0.0),
            V::Float(0.0)
        ])),
        Just(V::Table(toml::Table::new())),
        Just(V::Datetime(
            "1979-05-27T07:32:00Z".parse().expect("a datetime")
        )),
    ]
}

/// One change to a scene: (which leaf or table, counted in a walk of the document;
/// what to do; a value; a factor).
#[derive(Clone, Debug)]
enum Mutation {
    Replace(usize, toml::Value),
    Scale(usize, f64),
    Remove(usize),
    AddUnknownKey(usize),
    DuplicateArrayItem(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<usize>(), hostile_value()).prop_map(|(k, v)| Mutation::Replace(k, v)),
        3 => (any::<usize>(), prop::sample::select(vec![-1.0, 0.0, 1e-6, 0.01, 0.5, 2.0, 10.0, 1e3, 1e6]))
            .prop_map(|(k, f)| Mutation::Scale(k, f)),
        1 => any::<usize>().prop_map(Mutation::Remove),
        1 => any::<usize>().prop_map(Mutation::AddUnknownKey),
        1 => any::<usize>().prop_map(Mutation::DuplicateArrayItem),
    ]
}

/// Text-level damage after the document is written out again.
#[derive(Clone, Debug)]
enum Damage {
    None,
    Truncate(usize),
    InsertByte(usize, u8),
    DuplicateLine(usize),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        6 => Just(Damage::None),
        1 => any::<usize>().prop_map(Damage::Truncate),
        1 => (any::<usize>(), prop::sample::select(b"=[]{}\"',.#\n\t0x".to_vec()))
            .prop_map(|(k, b)| Damage::InsertByte(k, b)),
        1 => any::<usize>().prop_map(Damage::DuplicateLine),
    ]
}

/// Every value in the document, depth first, with the table or array holding it.
fn visit(
    v: &mut toml::Value,
    count: &mut usize,
    target: usize,
    f: &mut dyn FnMut(&mut toml::Value),
) {
    if *count == target {
        f(v);
    }
    *count += 1;
    match v {
        toml::Value::Table(t) => {
            for (_, x) in t.iter_mut() {
                visit(x, count, target, f);
            }
        }
        toml::Value::Array(a) => {
            for x in a.iter_mut() {
                visit(x, count, target, f);
            }
        }
        _ => {}
    }
}

fn size(v: &mut toml::Value) -> usize {
    let mut n = 0;
    visit(v, &mut n, usize::MAX, &mut |_| {});
    n
}

fn apply(doc: &mut toml::Value, m: &Mutation) {
    let n = size(doc).max(1);
    let mut count = 0;
    match m {
        Mutation::Replace(k, value) => visit(doc, &mut count, k % n, &mut |v| *v = value.clone()),
        Mutation::Scale(k, f) => visit(doc, &mut count, k % n, &mut |v| match v {
            toml::Value::Float(x) => *x *= f,
            toml::Value::Integer(i) => *i = (*i as f64 * f) as i64,
            toml::Value::Array(a) => {
                for x in a {
                    if let toml::Value::Float(x) = x {
                        *x *= f;
                    }
                }
            }
            _ => {}
        }),
        Mutation::Remove(k) => visit(doc, &mut count, k % n, &mut |v| match v {
            toml::Value::Table(t) => {
                if let Some(key) = t.keys().nth(k % t.len().max(1)).cloned() {
                    t.remove(&key);
                }
            }
            toml::Value::Array(a) if !a.is_empty() => {
                a.remove(k % a.len());
            }
            _ => {}
        }),
        Mutation::AddUnknownKey(k) => visit(doc, &mut count, k % n, &mut |v| {
            if let toml::Value::Table(t) = v {
                t.insert("colour".into(), toml::Value::String("red".into()));
            }
        }),
        Mutation::DuplicateArrayItem(k) => visit(doc, &mut count, k % n, &mut |v| {
            if let toml::Value::Array(a) = v
                && let Some(first) = a.first().cloned()
            {
                a.push(first);
            }
        }),
    }
}

fn damaged(text: String, d: &Damage) -> String {
    let boundary = |k: usize| {
        let mut k = k % (text.len() + 1);
        while !text.is_char_boundary(k) {
            k -= 1;
        }
        k
    };
    match *d {
        Damage::None => text,
        Damage::Truncate(k) => text[..boundary(k)].to_string(),
        Damage::InsertByte(k, b) => {
            let k = boundary(k);
            format!("{}{}{}", &text[..k], b as char, &text[k..])
        }
        Damage::DuplicateLine(k) => {
            let lines: Vec<&str> = text.lines().collect();
            let k = k % lines.len().max(1);
            let mut out = lines.clone();
            if let Some(l) = lines.get(k) {
                out.insert(k, l);
            }
            out.join("\n")
        }
    }
}

/// What every case must end in: a finite, complete result, or a located error.
fn check(text: &str) -> Result<(), TestCaseError> {
    let scene = match Scene::parse(text, Path::new("fuzz.toml"), "fuzz") {
        Err(e) => {
            prop_assert!(!e.field.is_empty(), "no field: {e}\n{text}");
            prop_assert!(e.line >= 1 && e.column >= 1, "no position: {e}\n{text}");
            prop_assert!(!e.message.is_empty(), "no message: {e}\n{text}");
            return Ok(());
        }
        Ok(s) => s,
    };
    prop_assert!(
        !scene.lattice.is_empty(),
        "an empty lattice was accepted\n{text}"
    );
    if scene.lattice.len() > RUN_PARTICLES {
        return Ok(());
    }
    let mut sim = scene.simulation(Some(1)).expect("one thread");
    let mut error = None;
    for _ in 0..RUN_STEPS {
        if let Err(e) = sim.step() {
            error = Some(e.to_string());
            break;
        }
    }
    if let Some(e) = &error {
        prop_assert!(e.contains("blew up"), "an unexpected error: {e}\n{text}");
    }
    let s = &sim.state;
    prop_assert!(s.is_finite(), "a non-finite state ({error:?})\n{text}");
    prop_assert!(s.max_speed().is_finite() && s.kinetic_energy().is_finite());
    for m in sim.piece_metrics() {
        prop_assert!(
            m.centroid_shift.is_finite() && m.shape_error.is_finite(),
            "piece metrics not finite: {m:?}\n{text}"
        );
    }
    prop_assert!(!sim.pieces().is_empty());
    Ok(())
}

fn cases() -> u32 {
    std::env::var("SECTIO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_scenes_run_or_fail_with_a_located_error(
        which in 0..SCENES.len(),
        mutations in prop::collection::vec(mutation(), 1..4),
        damage in damage(),
    ) {
        let mut doc: toml::Value = toml::from_str(SCENES[which]).expect("a shipped scene");
        // The scripted strokes start at once, so that the short run cuts (a mutation may
        // still move them).
        if let Some(toml::Value::Array(actions)) = doc.get_mut("actions") {
            for a in actions {
                if let Some(t) = a.as_table_mut() {
                    t.insert("at".into(), toml::Value::Float(0.0));
                }
            }
        }
        for m in &mutations {
            apply(&mut doc, m);
        }
        let text = match toml::to_string(&doc) {
            Ok(t) => t,
            // Some mutations make a document TOML cannot write (a table in an array of
            // values); their text would not exist for a user either.
            Err(_) => return Ok(()),
        };
        check(&damaged(text, &damage))?;
    }
}
