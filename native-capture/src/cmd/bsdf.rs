//! `lamina bsdf --query FILE.json` (cli.md): evaluate a model's BSDF for a batch of
//! direction pairs, or its directional albedo, with standard errors and timing.

use anyhow::{bail, Context, Result};
use lamina_core::bsdf::basic::{BasicModel, BasicParams};
use lamina_core::layered::{self, Estimator, LayeredParams, WalkConfig};
use lamina_core::math::V3;
use serde::Deserialize;
use serde_json::{json, Value};
use std::io::Read;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Query file (JSON, cli.md's format), or `-` for stdin.
    #[arg(long)]
    pub query: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QueryFile {
    model: String,
    params: Value,
    #[serde(default)]
    estimator: Option<Estimator>,
    #[serde(default = "default_bounces")]
    max_bounces: u32,
    #[serde(default = "default_samples")]
    samples: u64,
    #[serde(default = "default_seed")]
    seed: u64,
    queries: Vec<QueryItem>,
    // Fields of the worked examples (`expected`, `name`, `source`) are accepted and ignored.
    #[serde(default, rename = "expected")]
    _expected: Option<Value>,
    #[serde(default, rename = "name")]
    _name: Option<Value>,
    #[serde(default, rename = "source")]
    _source: Option<Value>,
}

fn default_bounces() -> u32 {
    32
}
fn default_samples() -> u64 {
    65536
}
fn default_seed() -> u64 {
    1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QueryItem {
    wi: Option<[f64; 3]>,
    wo: Option<[f64; 3]>,
    albedo_of: Option<[f64; 3]>,
}

enum Query {
    Point(V3<f64>, V3<f64>),
    Albedo(V3<f64>),
}

fn unit(v: [f64; 3], what: &str, i: usize) -> Result<V3<f64>> {
    let d = V3::from_array(v);
    let len = d.length();
    if !len.is_finite() || len < 1e-12 {
        bail!("query {i}: `{what}` must be a non-zero finite direction, got {v:?}");
    }
    Ok(d * (1.0 / len))
}

fn parse_queries(items: &[QueryItem]) -> Result<Vec<Query>> {
    items
        .iter()
        .enumerate()
        .map(|(i, q)| match (q.wi, q.wo, q.albedo_of) {
            (Some(wi), Some(wo), None) => Ok(Query::Point(unit(wi, "wi", i)?, unit(wo, "wo", i)?)),
            (None, None, Some(wi)) => Ok(Query::Albedo(unit(wi, "albedo_of", i)?)),
            _ => bail!("query {i}: give either `wi` and `wo`, or `albedo_of`"),
        })
        .collect()
}

pub fn run(args: Args) -> Result<()> {
    let text = if args.query == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("reading the query from stdin")?;
        s
    } else {
        std::fs::read_to_string(&args.query).with_context(|| format!("reading {}", args.query))?
    };
    let file: QueryFile = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: malformed query: {e}", args.query))?;
    let queries = parse_queries(&file.queries).with_context(|| args.query.clone())?;
    let start = Instant::now();
    let results = match file.model.as_str() {
        "layered" => run_layered(&file, &queries),
        "basic" => run_basic(&file, &queries),
        other => bail!(
            "{}: unknown model {other:?} (expected \"layered\" or \"basic\")",
            args.query
        ),
    }
    .with_context(|| args.query.clone())?;
    let out = json!({ "results": results, "seconds": start.elapsed().as_secs_f64() });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// The basic model is exact: standard errors are zero (cli.md).
fn run_basic(file: &QueryFile, queries: &[Query]) -> Result<Vec<Value>> {
    if file.estimator.is_some() {
        bail!("`estimator` applies to the layered model only");
    }
    let p: BasicParams = serde_json::from_value(file.params.clone())
        .map_err(|e| anyhow::anyhow!("basic params: {e}"))?;
    p.validate()
        .map_err(|e| anyhow::anyhow!("basic params: {e}"))?;
    let (model, texel) =
        BasicModel::from_params(&p).map_err(|e| anyhow::anyhow!("basic params: {e}"))?;
    let zero = [0.0; 3];
    Ok(queries
        .iter()
        .map(|q| match *q {
            Query::Point(wi, wo) => json!({ "value": model.eval(&texel, wi, wo), "stderr": zero }),
            Query::Albedo(wi) => {
                let (r, t) = model.albedo(&texel, wi);
                json!({ "reflectance": r, "transmittance": t,
                        "stderr_reflectance": zero, "stderr_transmittance": zero })
            }
        })
        .collect())
}

fn run_layered(file: &QueryFile, queries: &[Query]) -> Result<Vec<Value>> {
    let p: LayeredParams = serde_json::from_value(file.params.clone())
        .map_err(|e| anyhow::anyhow!("layered params: {e}"))?;
    p.validate()
        .map_err(|e| anyhow::anyhow!("layered params: {e}"))?;
    if file.samples == 0 {
        bail!("`samples` must be at least 1");
    }
    let cfg = WalkConfig {
        estimator: file.estimator.unwrap_or(Estimator::Preintegrated),
        max_bounces: file.max_bounces,
    };
    Ok(queries
        .iter()
        .enumerate()
        .map(|(i, q)| match *q {
            Query::Point(wi, wo) => {
                let e = layered::eval(&p, wi, wo, cfg, file.samples, file.seed, i as u64);
                json!({ "value": e.mean, "stderr": e.stderr })
            }
            Query::Albedo(wi) => {
                let (r, t) = layered::albedo(&p, wi, cfg, file.samples, file.seed, i as u64);
                json!({ "reflectance": r.mean, "transmittance": t.mean,
                        "stderr_reflectance": r.stderr, "stderr_transmittance": t.stderr })
            }
        })
        .collect())
}
