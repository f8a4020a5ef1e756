//! The worked examples of `model.md` for the basic model: `tests/data/basic_examples.json`
//! is a verbatim copy of the project's `spec/examples/basic.json` (queries in `cli.md`'s
//! format, each `expected` from an independent exact evaluation, ~1e-8 relative). The
//! model must reproduce them within 0.5 % (`model.md`, "Worked examples").

use lamina_core::bsdf::basic::{BasicModel, BasicParams};
use lamina_core::math::V3;
use serde::Deserialize;

#[derive(Deserialize)]
struct Example {
    name: String,
    model: String,
    params: BasicParams,
    queries: Vec<Query>,
    expected: Vec<Expected>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Query {
    Pair { wi: [f64; 3], wo: [f64; 3] },
    Albedo { albedo_of: [f64; 3] },
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Expected {
    Value {
        value: [f64; 3],
    },
    Albedo {
        reflectance: [f64; 3],
        transmittance: [f64; 3],
    },
}

fn unit(a: [f64; 3]) -> V3<f64> {
    V3::from_array(a).normalize()
}

/// `model.md`'s tolerance is 0.5 %; the tables' own accuracy is ~2e-4 (the examples
/// agree to 1.5e-5), so a second, tighter bound guards the tables against regressions.
fn check(what: &str, got: [f64; 3], want: [f64; 3]) {
    for c in 0..3 {
        assert!(
            (got[c] - want[c]).abs() <= 2e-4 * want[c].abs() + 1e-12,
            "{what} channel {c}: got {} want {} beyond the tables' accuracy",
            got[c],
            want[c]
        );
        let tol = 5e-3 * want[c].abs() + 1e-12;
        assert!(
            (got[c] - want[c]).abs() <= tol,
            "{what} channel {c}: got {} want {} (rel {:.2e})",
            got[c],
            want[c],
            (got[c] - want[c]) / want[c]
        );
    }
}

#[test]
fn reproduces_the_worked_examples() {
    let examples: Vec<Example> =
        serde_json::from_str(include_str!("data/basic_examples.json")).expect("valid JSON");
    assert!(!examples.is_empty());
    let mut checked = 0;
    for ex in &examples {
        assert_eq!(ex.model, "basic");
        assert_eq!(ex.queries.len(), ex.expected.len());
        let (model, texel) = BasicModel::from_params(&ex.params).expect("valid params");
        for (k, (q, e)) in ex.queries.iter().zip(&ex.expected).enumerate() {
            let what = format!("{} query {k}", ex.name);
            match (q, e) {
                (Query::Pair { wi, wo }, Expected::Value { value }) => {
                    check(&what, model.eval(&texel, unit(*wi), unit(*wo)), *value);
                }
                (
                    Query::Albedo { albedo_of },
                    Expected::Albedo {
                        reflectance,
                        transmittance,
                    },
                ) => {
                    let (r, t) = model.albedo(&texel, unit(*albedo_of));
                    check(&format!("{what} R"), r, *reflectance);
                    check(&format!("{what} T"), t, *transmittance);
                }
                _ => panic!("{what}: query and expected kinds differ"),
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 21);
}
