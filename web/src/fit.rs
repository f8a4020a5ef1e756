//! Fits in the browser: `lamina-core`'s layered phase split by texture tiles
//! ([`lamina_core::fit::layered::tiles`]) behind a step-wise API. Each dedicated Web
//! Worker holds one `FitWorker` (its own wasm instance, its tile's observations and
//! state); the page's main thread holds the `FitCoordinator` (the globals, a few numbers
//! per step) and only passes messages. Nothing is shared between workers: the coupling
//! terms travel in the messages (the normaliser and the globals' gradient summed by the
//! coordinator, a one-texel halo of the neighbours' textures for TV).
//!
//! A fit starts in two rounds, as `lamina fit` starts its layered phase: every worker
//! gathers its tile and scores the candidate starts on it ([`Prepared`]); the page sums
//! the scores and picks the lowest ([`choose`]); every worker begins at that candidate
//! ([`Prepared::begin`], no second gather).
//!
//! Messages are JSON strings (small: a halo is two texel rows); bulk data (radiances,
//! parameters, files) are typed arrays. Errors are one message naming the problem.
//! [`Session`] is the platform-free core of a worker (tested natively);
//! the `bindings` module wraps it for wasm-bindgen.

use lamina_core::bundle::io;
use lamina_core::bundle::Bundle;
use lamina_core::fit::albedo_init::{LayeredGlobals, TexelParams};
use lamina_core::fit::layered::tiles::{
    assemble, bands, halo_for, Halo, MaterialTile, TileApply, TileCoordinator, TileFit,
    TilePartial, TileStep,
};
use lamina_core::fit::layered::tiles::{summed_start, PreparedTile, StartScore};
use lamina_core::fit::layered::{globals_path_record, LayeredFitOptions};
use lamina_core::fit::obs::TexelRect;
use lamina_core::fit::Silent;
use lamina_core::material::Material;

/// Options of a browser fit: `LayeredFitOptions`' fields (any subset, the rest default)
/// as JSON.
pub fn parse_options(json: &str) -> Result<LayeredFitOptions, String> {
    let mut v = serde_json::to_value(LayeredFitOptions::default()).map_err(|e| e.to_string())?;
    if !json.trim().is_empty() {
        let user: serde_json::Value =
            serde_json::from_str(json).map_err(|e| format!("fit options: {e}"))?;
        let serde_json::Value::Object(u) = user else {
            return Err("fit options: expected a JSON object".into());
        };
        let serde_json::Value::Object(d) = &mut v else {
            return Err("fit options: internal".into());
        };
        for (k, x) in u {
            if !d.contains_key(&k) {
                return Err(format!("fit options: unknown option `{k}`"));
            }
            d.insert(k, x);
        }
    }
    serde_json::from_value(v).map_err(|e| format!("fit options: {e}"))
}

fn read_bundle(bytes: &[u8]) -> Result<Bundle, String> {
    io::read_bundle_zip(bytes).map_err(|e| format!("bundle: {e}"))
}

fn read_material(bytes: &[u8]) -> Result<Material, String> {
    io::read_material_zip(bytes).map_err(|e| format!("material: {e}"))
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, String> {
    serde_json::to_string(v).map_err(|e| e.to_string())
}

fn parse<T: serde::de::DeserializeOwned>(what: &str, s: &str) -> Result<T, String> {
    serde_json::from_str(s).map_err(|e| format!("{what}: {e}"))
}

/// The tiles of a fit of `material` over `n` workers: horizontal bands with about the same
/// number of mask texels, as JSON `[{"x0","y0","x1","y1"}, …]`.
pub fn tiles_json(material: &[u8], n: usize) -> Result<String, String> {
    let m = read_material(material)?;
    json(&bands(&m.mask, n))
}

/// A worker's tile: observations and state.
pub struct Session {
    tile: MaterialTile,
    opts: LayeredFitOptions,
}

/// What a worker reports once its tile is ready.
#[derive(serde::Serialize)]
struct Info {
    texels: usize,
    observations: usize,
    holdout_observations: usize,
    iteration: usize,
    width: usize,
    height: usize,
    globals: LayeredGlobals,
}

/// A worker's tile gathered and its candidate starts scored, not yet started: the page
/// sums each candidate's scores over the tiles, picks the lowest ([`choose`]; `lamina
/// fit`'s rule, `lamina_core::fit::start`) and starts every tile from it
/// ([`Prepared::begin`]).
pub struct Prepared {
    tile: PreparedTile,
    opts: LayeredFitOptions,
}

impl Prepared {
    /// Gathers the tile `rect` (JSON) of `bundle` on `material`'s shape and maps and scores
    /// its candidate starts (a basic material: its own globals and the coarse ones its fit
    /// record holds; a layered material: itself).
    pub fn new(bundle: &[u8], material: &[u8], rect: &str, options: &str) -> Result<Self, String> {
        let opts = parse_options(options)?;
        let rect: TexelRect = parse("tile", rect)?;
        let (b, m) = (read_bundle(bundle)?, read_material(material)?);
        let tile = PreparedTile::new(&b, &m, rect, opts.loss, &Silent)
            .map_err(|e| format!("fit start: {e}"))?;
        Ok(Self { tile, opts })
    }

    /// The candidates' scores over this tile, JSON `[{"globals", "sums": {"residual",
    /// "photo"}}, …]` (empty for a layered material).
    pub fn scores(&self) -> Result<String, String> {
        json(&self.tile.starts.scores)
    }

    /// Whether `candidate` names one of this tile's starts (the error names the count).
    pub fn check_candidate(&self, candidate: usize) -> Result<(), String> {
        self.tile
            .check_candidate(candidate)
            .map_err(|e| format!("fit start: {e}"))
    }

    /// Starts the tile at candidate `candidate` ([`choose`]'s).
    pub fn begin(self, candidate: usize) -> Result<Session, String> {
        let tile = self
            .tile
            .begin(candidate, &self.opts, &Silent)
            .map_err(|e| format!("fit start: {e}"))?;
        Ok(Session {
            tile,
            opts: self.opts,
        })
    }
}

impl Session {
    /// Takes up a tile's checkpoint ([`Session::state`]).
    pub fn resume(
        bundle: &[u8],
        material: &[u8],
        state: &str,
        options: &str,
    ) -> Result<Self, String> {
        let opts = parse_options(options)?;
        let fit: TileFit = parse("tile checkpoint", state)?;
        let (b, m) = (read_bundle(bundle)?, read_material(material)?);
        let tile =
            MaterialTile::resume(&b, &m, fit, &Silent).map_err(|e| format!("fit resume: {e}"))?;
        Ok(Self { tile, opts })
    }

    pub fn info(&self) -> Result<String, String> {
        let t = &self.tile;
        json(&Info {
            texels: t.train.len(),
            observations: t.train.obs.len(),
            holdout_observations: t.holdout.obs.len(),
            iteration: t.fit.state.iteration,
            width: t.train.width,
            height: t.train.height,
            globals: t.globals,
        })
    }

    pub fn radiances(&self) -> Vec<f32> {
        TileFit::radiances(&self.tile.train)
    }

    /// Step, first half: the tile's partial sums for a [`TileStep`].
    pub fn partial(&mut self, step: &str) -> Result<String, String> {
        let req: TileStep = parse("step request", step)?;
        let p = self
            .tile
            .fit
            .partial(&self.tile.train, &self.opts, &req, &Silent)
            .map_err(|e| format!("fit step: {e}"))?;
        json(&p)
    }

    /// Step, second half: apply a [`TileApply`]; returns the tile's border.
    pub fn apply(&mut self, apply: &str) -> Result<String, String> {
        let a: TileApply = parse("apply request", apply)?;
        let h = self
            .tile
            .fit
            .apply(&self.tile.train, &self.opts, &a)
            .map_err(|e| format!("fit step: {e}"))?;
        json(&h)
    }

    pub fn border(&self) -> Result<String, String> {
        json(&self.tile.fit.border(&self.tile.train))
    }

    /// Held-out sums `{num, den, n}` at the current parameters (`samples` paths per
    /// observation and channel).
    pub fn holdout(&self, samples: u32) -> Result<String, String> {
        let (num, den, n) = self
            .tile
            .holdout(u64::from(samples.max(1)), self.opts.seed ^ 0x401d);
        json(&serde_json::json!({"num": num, "den": den, "n": n}))
    }

    pub fn state(&self) -> Result<String, String> {
        json(&self.tile.fit)
    }

    pub fn iteration(&self) -> usize {
        self.tile.fit.state.iteration
    }

    /// The tile's observed texels (grid indices).
    pub fn texels(&self) -> Vec<u32> {
        self.tile.train.texels.clone()
    }

    /// The tile's parameters, 12 per texel (`TexelParams` order, flattened).
    pub fn params(&self) -> Vec<f64> {
        self.tile
            .fit
            .fit()
            .texels
            .iter()
            .flat_map(|p| p.iter().flatten().copied().collect::<Vec<_>>())
            .collect()
    }
}

/// The refined material (a `.laminamat` zip) from every tile's texels and parameters
/// ([`Session::texels`], [`Session::params`], concatenated), the coordinator's globals
/// and a fit record (JSON), on `material`'s shape; unobserved texels take the nearest
/// observed value, as `lamina fit` does.
pub fn material_zip(
    material: &[u8],
    texels: &[u32],
    params: &[f64],
    globals: &str,
    record: &str,
) -> Result<Vec<u8>, String> {
    let m = read_material(material)?;
    if params.len() != 12 * texels.len() {
        return Err(format!(
            "{} parameters for {} texels (12 each expected)",
            params.len(),
            texels.len()
        ));
    }
    let p: Vec<TexelParams> = params
        .chunks_exact(12)
        .map(|c| {
            let mut t = [[0.0; 3]; 4];
            for (q, tq) in t.iter_mut().enumerate() {
                tq.copy_from_slice(&c[3 * q..3 * q + 3]);
            }
            t
        })
        .collect();
    let g: LayeredGlobals = parse("globals", globals)?;
    let rec: serde_json::Value = if record.trim().is_empty() {
        serde_json::Value::Null
    } else {
        parse("fit record", record)?
    };
    let (obs, fit) = assemble(m.width, m.height, &[(texels.to_vec(), p)], g, Vec::new())
        .map_err(|e| e.to_string())?;
    let out = fit
        .to_material(&obs, m.object_plane, &m.height_mm, &m.mask, rec)
        .map_err(|e| e.to_string())?;
    io::write_material_zip(&out).map_err(|e| e.to_string())
}

/// A material (`.laminamat` bytes) as binary glTF (core's exporter, default options).
pub fn glb_of(material: &[u8]) -> Result<Vec<u8>, String> {
    let m = read_material(material)?;
    lamina_core::export::gltf::material_to_glb(&m, &Default::default()).map_err(|e| e.to_string())
}

/// The start every tile takes: the candidate whose scores, summed over the tiles (JSON:
/// one [`Prepared::scores`] array per tile), give the lowest plain relative error;
/// JSON `{"chosen", "relative_errors": […], "globals": […]}`. No candidates (a layered
/// material): candidate 0, which starts it from itself.
pub fn choose(per_tile: &str) -> Result<String, String> {
    let tiles: Vec<Vec<StartScore>> = parse("start scores", per_tile)?;
    json(&summed_start(&tiles).map_err(|e| e.to_string())?)
}

/// The coordinator's side (main thread): the globals, the tiles' borders, the reduction.
pub struct Coordinator {
    inner: TileCoordinator,
    opts: LayeredFitOptions,
    rects: Vec<TexelRect>,
    width: usize,
    borders: Vec<Halo>,
}

impl Coordinator {
    /// `tiles` (JSON rects), the starting globals (JSON), every tile's observed texel
    /// count summed, and all tiles' radiances (concatenated).
    pub fn new(
        tiles: &str,
        width: usize,
        globals: &str,
        options: &str,
        total_texels: usize,
        radiances: &[f32],
    ) -> Result<Self, String> {
        let opts = parse_options(options)?;
        let rects: Vec<TexelRect> = parse("tiles", tiles)?;
        let g: LayeredGlobals = parse("globals", globals)?;
        let inner = TileCoordinator::new(&g, &opts, total_texels, radiances.iter().copied());
        Ok(Self {
            borders: vec![Halo::default(); rects.len()],
            inner,
            opts,
            rects,
            width,
        })
    }

    /// Takes up a checkpoint ([`Coordinator::state`]).
    pub fn resume(tiles: &str, width: usize, state: &str, options: &str) -> Result<Self, String> {
        let opts = parse_options(options)?;
        let rects: Vec<TexelRect> = parse("tiles", tiles)?;
        let inner: TileCoordinator = parse("coordinator checkpoint", state)?;
        Ok(Self {
            borders: vec![Halo::default(); rects.len()],
            inner,
            opts,
            rects,
            width,
        })
    }

    /// Records tile `k`'s border (after its start or each apply).
    pub fn set_border(&mut self, k: usize, border: &str) -> Result<(), String> {
        let h: Halo = parse("border", border)?;
        let slot = self
            .borders
            .get_mut(k)
            .ok_or_else(|| format!("no tile {k}"))?;
        *slot = h;
        Ok(())
    }

    /// The next step's request for tile `k`.
    pub fn request(&self, k: usize) -> Result<String, String> {
        let r = self.rects.get(k).ok_or_else(|| format!("no tile {k}"))?;
        json(&self.inner.request(halo_for(*r, self.width, &self.borders)))
    }

    /// Sums the tiles' partials (a JSON array, one per tile) and steps the globals;
    /// returns what every tile applies.
    pub fn reduce(&mut self, partials: &str) -> Result<String, String> {
        let p: Vec<TilePartial> = parse("partials", partials)?;
        if p.len() != self.rects.len() {
            return Err(format!(
                "{} partials for {} tiles",
                p.len(),
                self.rects.len()
            ));
        }
        let a = self
            .inner
            .reduce(&p, &self.opts)
            .map_err(|e| e.to_string())?;
        json(&a)
    }

    pub fn iteration(&self) -> usize {
        self.inner.iteration
    }

    pub fn iterations(&self) -> usize {
        self.opts.iterations
    }

    pub fn globals(&self) -> Result<String, String> {
        json(&self.inner.globals())
    }

    /// `{iteration, losses, objective, globals}`.
    pub fn progress(&self) -> Result<String, String> {
        json(&serde_json::json!({
            "iteration": self.inner.iteration,
            "iterations": self.opts.iterations,
            "losses": self.inner.losses,
            "objective": self.inner.objective,
            "globals": self.inner.globals(),
        }))
    }

    /// The globals' path as `lamina fit`'s record holds it ([`globals_path_record`]), for
    /// the refined material's record (not part of every step's [`Self::progress`]).
    pub fn globals_path(&self) -> Result<String, String> {
        json(&globals_path_record(
            &self.inner.globals_path,
            &self.inner.globals(),
            self.inner.iteration,
        ))
    }

    pub fn state(&self) -> Result<String, String> {
        json(&self.inner)
    }
}

#[cfg(target_arch = "wasm32")]
pub mod bindings {
    use super::*;
    use wasm_bindgen::prelude::*;

    fn e(s: String) -> JsError {
        JsError::new(&s)
    }

    /// The tiles of a fit of a material over `n` workers (JSON).
    #[wasm_bindgen(js_name = fitTiles)]
    pub fn fit_tiles(material: &[u8], n: usize) -> Result<String, JsError> {
        tiles_json(material, n).map_err(e)
    }

    /// The refined `.laminamat` from the tiles' texels and parameters.
    #[wasm_bindgen(js_name = fitMaterial)]
    pub fn fit_material(
        material: &[u8],
        texels: &[u32],
        params: &[f64],
        globals: &str,
        record: &str,
    ) -> Result<Vec<u8>, JsError> {
        material_zip(material, texels, params, globals, record).map_err(e)
    }

    /// The start every tile takes, from every tile's `FitPrepared.scores()` (a JSON array of
    /// them; `choose`).
    #[wasm_bindgen(js_name = chooseStart)]
    pub fn choose_start(per_tile: &str) -> Result<String, JsError> {
        choose(per_tile).map_err(e)
    }

    /// A `.laminamat` as `.glb`.
    #[wasm_bindgen(js_name = exportGlb)]
    pub fn export_glb(material: &[u8]) -> Result<Vec<u8>, JsError> {
        glb_of(material).map_err(e)
    }

    /// One tile of a fit gathered and its start candidates scored (`Prepared`).
    #[wasm_bindgen]
    pub struct FitPrepared {
        p: Option<Prepared>,
    }

    #[wasm_bindgen]
    impl FitPrepared {
        pub fn prepare(
            bundle: &[u8],
            material: &[u8],
            rect: &str,
            options: &str,
        ) -> Result<FitPrepared, JsError> {
            Ok(FitPrepared {
                p: Some(Prepared::new(bundle, material, rect, options).map_err(e)?),
            })
        }
        fn prepared(&self) -> Result<&Prepared, JsError> {
            self.p
                .as_ref()
                .ok_or_else(|| JsError::new("this tile has already begun"))
        }
        pub fn scores(&self) -> Result<String, JsError> {
            self.prepared()?.scores().map_err(e)
        }
        /// Starts the tile at candidate `candidate` (once).
        pub fn begin(&mut self, candidate: usize) -> Result<FitWorker, JsError> {
            // A wrong index leaves the prepared tile as it was, so the page can retry.
            self.prepared()?.check_candidate(candidate).map_err(e)?;
            let p = self
                .p
                .take()
                .ok_or_else(|| JsError::new("this tile has already begun"))?;
            Ok(FitWorker {
                s: p.begin(candidate).map_err(e)?,
            })
        }
    }

    /// One tile of a fit, in a dedicated worker.
    #[wasm_bindgen]
    pub struct FitWorker {
        s: Session,
    }

    #[wasm_bindgen]
    impl FitWorker {
        /// Takes up a tile checkpoint (`state()`).
        pub fn resume(
            bundle: &[u8],
            material: &[u8],
            state: &str,
            options: &str,
        ) -> Result<FitWorker, JsError> {
            Ok(FitWorker {
                s: Session::resume(bundle, material, state, options).map_err(e)?,
            })
        }
        pub fn info(&self) -> Result<String, JsError> {
            self.s.info().map_err(e)
        }
        pub fn radiances(&self) -> Vec<f32> {
            self.s.radiances()
        }
        pub fn partial(&mut self, step: &str) -> Result<String, JsError> {
            self.s.partial(step).map_err(e)
        }
        pub fn apply(&mut self, apply: &str) -> Result<String, JsError> {
            self.s.apply(apply).map_err(e)
        }
        pub fn border(&self) -> Result<String, JsError> {
            self.s.border().map_err(e)
        }
        pub fn holdout(&self, samples: u32) -> Result<String, JsError> {
            self.s.holdout(samples).map_err(e)
        }
        pub fn state(&self) -> Result<String, JsError> {
            self.s.state().map_err(e)
        }
        pub fn iteration(&self) -> usize {
            self.s.iteration()
        }
        pub fn texels(&self) -> Vec<u32> {
            self.s.texels()
        }
        pub fn params(&self) -> Vec<f64> {
            self.s.params()
        }
    }

    /// The main thread's side of a fit.
    #[wasm_bindgen]
    pub struct FitCoordinator {
        c: Coordinator,
    }

    #[wasm_bindgen]
    impl FitCoordinator {
        #[wasm_bindgen(constructor)]
        pub fn new(
            tiles: &str,
            width: usize,
            globals: &str,
            options: &str,
            total_texels: usize,
            radiances: &[f32],
        ) -> Result<FitCoordinator, JsError> {
            Ok(FitCoordinator {
                c: Coordinator::new(tiles, width, globals, options, total_texels, radiances)
                    .map_err(e)?,
            })
        }
        pub fn resume(
            tiles: &str,
            width: usize,
            state: &str,
            options: &str,
        ) -> Result<FitCoordinator, JsError> {
            Ok(FitCoordinator {
                c: Coordinator::resume(tiles, width, state, options).map_err(e)?,
            })
        }
        #[wasm_bindgen(js_name = setBorder)]
        pub fn set_border(&mut self, k: usize, border: &str) -> Result<(), JsError> {
            self.c.set_border(k, border).map_err(e)
        }
        pub fn request(&self, k: usize) -> Result<String, JsError> {
            self.c.request(k).map_err(e)
        }
        pub fn reduce(&mut self, partials: &str) -> Result<String, JsError> {
            self.c.reduce(partials).map_err(e)
        }
        pub fn iteration(&self) -> usize {
            self.c.iteration()
        }
        pub fn iterations(&self) -> usize {
            self.c.iterations()
        }
        pub fn globals(&self) -> Result<String, JsError> {
            self.c.globals().map_err(e)
        }
        pub fn progress(&self) -> Result<String, JsError> {
            self.c.progress().map_err(e)
        }
        #[wasm_bindgen(js_name = globalsPath)]
        pub fn globals_path(&self) -> Result<String, JsError> {
            self.c.globals_path().map_err(e)
        }
        pub fn state(&self) -> Result<String, JsError> {
            self.c.state().map_err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_merge_over_the_defaults_and_unknown_ones_are_refused() {
        let o = parse_options(r#"{"iterations": 7, "tv_weight": 0.1}"#).unwrap();
        assert_eq!(o.iterations, 7);
        assert_eq!(o.samples, LayeredFitOptions::default().samples);
        let t = parse_options(r#"{"thickness_tv_weight": 1}"#).unwrap();
        assert_eq!(t.thickness_tv_weight, 1.0);
        let off = parse_options(r#"{"outlier_loss_ratio": 0}"#).unwrap();
        assert_eq!(off.outlier_loss_ratio, 0.0);
        assert_eq!(
            o.outlier_loss_ratio,
            LayeredFitOptions::default().outlier_loss_ratio
        );
        assert!(parse_options(r#"{"iterationz": 7}"#)
            .unwrap_err()
            .contains("iterationz"));
        assert!(parse_options("[1]").is_err());
        assert_eq!(parse_options("").unwrap(), LayeredFitOptions::default());
    }
}
