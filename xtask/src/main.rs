//! Build chores: `cargo xtask <task>`.
//!
//! - `cargo xtask wasm`: build `lamina-core` and `lamina-web` for `wasm32-unknown-unknown`.
//! - `cargo xtask www`: install what the page needs (wasm target, the pinned
//!   `wasm-bindgen-cli`, the npm packages of `www/`), build the wasm module, bind it into
//!   `www/pkg/` and shrink it with `wasm-opt` (npm `binaryen`: Debian's is too old and
//!   silently breaks the module); fails if the module gzipped is over its download budget.
//! - `cargo xtask serve [--port N] [--no-build]`: `www`, then serve `www/` on 127.0.0.1
//!   only and print the URL.

use anyhow::{bail, Context, Result};
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Must equal the workspace's `wasm-bindgen` pin (root Cargo.toml).
const WASM_BINDGEN_VERSION: &str = "0.2.130";

/// The page's wasm module, gzipped as a server sends it, may not exceed this
/// (BENCHMARKS.md, "Browser viewer": the 2 MB target).
const WASM_GZIP_BUDGET_BYTES: u64 = 2_000_000;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = args.first().cloned().unwrap_or_default();
    match task.as_str() {
        "wasm" => wasm(),
        "www" => www(),
        "serve" => {
            let mut port = 8080u16;
            let mut build = true;
            let mut it = args.iter().skip(1);
            while let Some(a) = it.next() {
                match a.as_str() {
                    "--port" => {
                        port = it
                            .next()
                            .context("--port needs a number")?
                            .parse()
                            .context("--port needs a number")?
                    }
                    "--no-build" => build = false,
                    other => bail!("unknown option {other:?} (serve [--port N] [--no-build])"),
                }
            }
            if build {
                www()?;
            }
            serve(&root()?.join("www"), port)
        }
        _ => {
            eprintln!("usage: cargo xtask <wasm | www | serve [--port N] [--no-build]>");
            bail!("unknown task {task:?}")
        }
    }
}

fn root() -> Result<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    Ok(dir
        .parent()
        .context("xtask has no parent folder")?
        .to_path_buf())
}

fn run(cmd: &mut Command) -> Result<()> {
    let status = cmd.status().with_context(|| format!("running {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

fn output(cmd: &mut Command) -> Option<String> {
    let out = cmd.output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

fn target_dir(root: &Path) -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target"))
}

fn ensure_wasm_target() -> Result<()> {
    let installed =
        output(Command::new("rustup").args(["target", "list", "--installed"])).unwrap_or_default();
    if !installed
        .lines()
        .any(|l| l.trim() == "wasm32-unknown-unknown")
    {
        run(Command::new("rustup").args(["target", "add", "wasm32-unknown-unknown"]))?;
    }
    Ok(())
}

fn wasm() -> Result<()> {
    ensure_wasm_target()?;
    run(Command::new("cargo").args([
        "build",
        "-p",
        "lamina-core",
        "-p",
        "lamina-web",
        "--no-default-features",
        "--target",
        "wasm32-unknown-unknown",
        "--release",
    ]))
}

/// Installs `wasm-bindgen-cli` at the pinned version unless it is already on PATH.
fn ensure_wasm_bindgen() -> Result<()> {
    let have = output(Command::new("wasm-bindgen").arg("--version")).unwrap_or_default();
    if have.split_whitespace().nth(1) == Some(WASM_BINDGEN_VERSION) {
        return Ok(());
    }
    eprintln!("installing wasm-bindgen-cli {WASM_BINDGEN_VERSION} (a few minutes, once)");
    run(Command::new("cargo").args([
        "install",
        "wasm-bindgen-cli",
        "--version",
        WASM_BINDGEN_VERSION,
    ]))
}

/// `npm ci` in www/ when its node_modules is missing or older than the lock file.
fn ensure_npm(www: &Path) -> Result<()> {
    let lock = www.join("package-lock.json");
    let marker = www.join("node_modules/.package-lock.json");
    let fresh = match (std::fs::metadata(&lock), std::fs::metadata(&marker)) {
        (Ok(l), Ok(m)) => match (l.modified(), m.modified()) {
            (Ok(l), Ok(m)) => m >= l,
            _ => false,
        },
        _ => false,
    };
    if !fresh {
        run(Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund"])
            .current_dir(www))?;
    }
    Ok(())
}

fn www() -> Result<()> {
    let root = root()?;
    let www = root.join("www");
    ensure_wasm_target()?;
    ensure_wasm_bindgen()?;
    ensure_npm(&www)?;
    run(Command::new("cargo")
        .args([
            "build",
            "-p",
            "lamina-web",
            "--target",
            "wasm32-unknown-unknown",
            "--release",
        ])
        .current_dir(&root))?;
    let wasm = target_dir(&root).join("wasm32-unknown-unknown/release/lamina_web.wasm");
    let pkg = www.join("pkg");
    run(Command::new("wasm-bindgen")
        .arg("--target")
        .arg("web")
        .arg("--no-typescript")
        .arg("--out-dir")
        .arg(&pkg)
        .arg(&wasm))?;
    let bg = pkg.join("lamina_web_bg.wasm");
    let opt = www.join("node_modules/.bin/wasm-opt");
    run(Command::new(&opt)
        .args([
            "-Oz",
            "--enable-bulk-memory",
            "--enable-nontrapping-float-to-int",
            "--enable-sign-ext",
            "--enable-mutable-globals",
            "--enable-reference-types",
            "--enable-multivalue",
            "--strip-debug",
        ])
        .arg(&bg)
        .arg("-o")
        .arg(&bg))?;
    let name = "www/pkg/lamina_web_bg.wasm";
    let bytes = std::fs::read(&bg).with_context(|| format!("cannot read {}", bg.display()))?;
    let gzipped = gzip(&bytes)?.len() as u64;
    eprintln!("{name}: {} bytes, {gzipped} bytes gzipped", bytes.len());
    within_budget(name, gzipped, WASM_GZIP_BUDGET_BYTES)
}

/// `bytes` gzipped at the best compression (about `gzip -9`).
fn gzip(bytes: &[u8]) -> Result<Vec<u8>> {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    gz.write_all(bytes)?;
    Ok(gz.finish()?)
}

/// An error naming the file and both sizes when `gzipped` is over `budget`.
fn within_budget(name: &str, gzipped: u64, budget: u64) -> Result<()> {
    if gzipped > budget {
        bail!(
            "{name} is {gzipped} bytes gzipped, over its download budget of {budget} bytes \
             (BENCHMARKS.md, \"Browser viewer\"): trim the module before shipping it"
        );
    }
    Ok(())
}

/// A static file server for `www/` on 127.0.0.1 only (GET and HEAD).
fn serve(dir: &Path, port: u16) -> Result<()> {
    let listener = TcpListener::bind(("127.0.0.1", port))
        .with_context(|| format!("cannot listen on 127.0.0.1:{port}"))?;
    let addr = listener.local_addr()?;
    println!("Lamina is served at http://{addr}/ (Ctrl-C stops)");
    let _ = std::io::stdout().flush();
    let dir = dir.canonicalize().context("www/ is missing")?;
    for stream in listener.incoming() {
        match stream {
            Ok(s) => {
                if let Err(e) = handle(&dir, s) {
                    eprintln!("request failed: {e}");
                }
            }
            Err(e) => eprintln!("connection failed: {e}"),
        }
    }
    Ok(())
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("wasm") => "application/wasm",
        Some("css") => "text/css; charset=utf-8",
        Some("json") => "application/json",
        Some("png") => "image/png",
        _ => "application/octet-stream",
    }
}

fn handle(dir: &Path, mut stream: TcpStream) -> Result<()> {
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    // Drain the headers.
    loop {
        let mut h = String::new();
        if reader.read_line(&mut h)? == 0 || h == "\r\n" || h == "\n" {
            break;
        }
    }
    let mut parts = line.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or("/"));
    let path = target.split(['?', '#']).next().unwrap_or("/");
    let rel = if path.ends_with('/') {
        format!("{path}index.html")
    } else {
        path.to_string()
    };
    let file = dir.join(rel.trim_start_matches('/'));
    let ok = !rel.split('/').any(|c| c == "..")
        && file
            .canonicalize()
            .is_ok_and(|f| f.starts_with(dir) && f.is_file());
    if !(method == "GET" || method == "HEAD") || !ok {
        let body = b"not found";
        write!(
            stream,
            "HTTP/1.1 404 Not Found\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        )?;
        stream.write_all(body)?;
        return Ok(());
    }
    let body = std::fs::read(&file)?;
    write!(
        stream,
        "HTTP/1.1 200 OK\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-cache\r\nConnection: close\r\n\r\n",
        content_type(&file),
        body.len()
    )?;
    if method == "GET" {
        stream.write_all(&body)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_fails_only_over_it() {
        assert!(within_budget("m.wasm", 2_000_000, 2_000_000).is_ok());
        let err = within_budget("m.wasm", 2_000_001, 2_000_000)
            .unwrap_err()
            .to_string();
        assert!(err.contains("m.wasm") && err.contains("2000001") && err.contains("2000000"));
    }

    #[test]
    fn gzip_makes_a_gzip_stream_that_inflates_back() {
        use std::io::Read;
        let data: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        let stream = gzip(&data).unwrap();
        assert!(
            stream.len() < data.len() / 10,
            "a periodic input compresses well: {}",
            stream.len()
        );
        let mut back = Vec::new();
        flate2::read::GzDecoder::new(&stream[..])
            .read_to_end(&mut back)
            .unwrap();
        assert_eq!(back, data);
    }
}
