//! `view --serve`: the page and the recordings it links over plain HTTP on 127.0.0.1, for a
//! browser that will not play `file://` video, or one on another machine through an SSH tunnel.
//! The root is the deepest folder holding the page and every run (the page links the runs
//! relative to itself); nothing outside it is served. GET and HEAD only, byte ranges for video
//! seeking, one thread per connection: a viewer for one person, not a web server.

use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};

use anyhow::{Context, Result};

/// The deepest folder that holds every path (canonical).
pub fn common_root(paths: &[PathBuf]) -> Result<PathBuf> {
    let mut root: Option<PathBuf> = None;
    for p in paths {
        let p = std::fs::canonicalize(p).with_context(|| format!("cannot resolve {}", p.display()))?;
        root = Some(match root {
            None => p,
            Some(r) => r.components().zip(p.components()).take_while(|(a, b)| a == b).map(|(a, _)| a).collect(),
        });
    }
    root.context("nothing to serve")
}

/// Serves `root` on 127.0.0.1:`port` (0: any free port) until the process is stopped; `ready`
/// is told the address of `page` once the socket listens.
pub fn serve(root: &Path, page: &Path, port: u16, ready: impl FnOnce(&str)) -> Result<()> {
    let root = std::fs::canonicalize(root).with_context(|| format!("cannot resolve {}", root.display()))?;
    let page = std::fs::canonicalize(page)?;
    let rel = page.strip_prefix(&root).context("the page is outside the served folder")?;
    let listener = TcpListener::bind(("127.0.0.1", port)).with_context(|| format!("cannot listen on 127.0.0.1:{port}"))?;
    let addr = listener.local_addr()?;
    let path: Vec<String> = rel.components().map(|c| percent_encode(&c.as_os_str().to_string_lossy())).collect();
    ready(&format!("http://{addr}/{}", path.join("/")));
    for stream in listener.incoming().flatten() {
        let root = root.clone();
        std::thread::spawn(move || {
            // A client that goes away mid-answer is its own business.
            let _ = answer(stream, &root);
        });
    }
    Ok(())
}

fn answer(stream: TcpStream, root: &Path) -> std::io::Result<()> {
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    let mut range = None;
    loop {
        let mut header = String::new();
        if reader.read_line(&mut header)? == 0 || header.trim().is_empty() {
            break;
        }
        if let Some((name, value)) = header.split_once(':') {
            if name.eq_ignore_ascii_case("range") {
                range = Some(value.trim().to_string());
            }
        }
    }
    let mut out = stream;
    let mut words = line.split_whitespace();
    let (method, target) = (words.next().unwrap_or(""), words.next().unwrap_or(""));
    if method != "GET" && method != "HEAD" {
        return status(&mut out, "405 Method Not Allowed");
    }
    let Some(file) = resolve(root, target) else {
        return status(&mut out, "404 Not Found");
    };
    let Ok(mut f) = std::fs::File::open(&file) else {
        return status(&mut out, "404 Not Found");
    };
    let len = f.metadata()?.len();
    let (code, start, end) = match range.as_deref().and_then(|r| byte_range(r, len)) {
        Some((a, b)) => ("206 Partial Content", a, b),
        None if range.is_some() && len > 0 => return status(&mut out, "416 Range Not Satisfiable"),
        None => ("200 OK", 0, len.saturating_sub(1)),
    };
    let count = if len == 0 { 0 } else { end - start + 1 };
    let mut head = format!(
        "HTTP/1.1 {code}\r\nContent-Type: {}\r\nContent-Length: {count}\r\nAccept-Ranges: bytes\r\nConnection: close\r\n",
        content_type(&file)
    );
    if code.starts_with("206") {
        head.push_str(&format!("Content-Range: bytes {start}-{end}/{len}\r\n"));
    }
    head.push_str("\r\n");
    out.write_all(head.as_bytes())?;
    if method == "GET" && count > 0 {
        f.seek(SeekFrom::Start(start))?;
        std::io::copy(&mut f.take(count), &mut out)?;
    }
    out.flush()
}

fn status(out: &mut TcpStream, code: &str) -> std::io::Result<()> {
    write!(out, "HTTP/1.1 {code}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
}

/// The file a request path names inside `root`: decoded, no `..`, resolved (links included)
/// to a file under `root`; a folder serves its index.html.
fn resolve(root: &Path, target: &str) -> Option<PathBuf> {
    let path = percent_decode(target.split(['?', '#']).next()?)?;
    let rel = Path::new(path.trim_start_matches('/'));
    if rel.components().any(|c| !matches!(c, Component::Normal(_))) {
        return None;
    }
    let mut file = std::fs::canonicalize(root.join(rel)).ok()?;
    if file.is_dir() {
        file = file.join("index.html");
    }
    (file.starts_with(root) && file.is_file()).then_some(file)
}

/// `bytes=A-B`, `bytes=A-` or `bytes=-N` of a file of `len` bytes: the inclusive range, or None
/// when it is not one range inside the file.
fn byte_range(spec: &str, len: u64) -> Option<(u64, u64)> {
    let (a, b) = spec.strip_prefix("bytes=")?.split_once('-')?;
    let (start, end) = match (a.trim(), b.trim()) {
        ("", n) => (len.checked_sub(n.parse().ok()?)?, len.checked_sub(1)?),
        (a, "") => (a.parse().ok()?, len.checked_sub(1)?),
        (a, b) => (a.parse().ok()?, b.parse::<u64>().ok()?.min(len.checked_sub(1)?)),
    };
    (start <= end && end < len).then_some((start, end))
}

fn content_type(file: &Path) -> &'static str {
    match file.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "mp4" => "video/mp4",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "json" | "jsonl" => "application/json",
        "md" | "csv" | "tex" | "txt" | "log" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

fn percent_decode(s: &str) -> Option<String> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| if b.is_ascii_alphanumeric() || b"-._~".contains(&b) { (b as char).to_string() } else { format!("%{b:02X}") })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_as_browsers_ask_for_them() {
        assert_eq!(byte_range("bytes=0-", 100), Some((0, 99)));
        assert_eq!(byte_range("bytes=10-19", 100), Some((10, 19)));
        assert_eq!(byte_range("bytes=90-200", 100), Some((90, 99)), "an end past the file is cut to it");
        assert_eq!(byte_range("bytes=-10", 100), Some((90, 99)));
        assert_eq!(byte_range("bytes=100-", 100), None);
        assert_eq!(byte_range("bytes=5-2", 100), None);
        assert_eq!(byte_range("items=0-1", 100), None);
    }

    #[test]
    fn only_files_under_the_root_are_served() {
        let tmp = tempfile::tempdir().unwrap();
        let root = std::fs::canonicalize(tmp.path()).unwrap().join("root");
        std::fs::create_dir_all(root.join("view")).unwrap();
        std::fs::write(root.join("view/index.html"), "page").unwrap();
        std::fs::write(root.join("a b.mp4"), "video").unwrap();
        std::fs::write(tmp.path().join("secret"), "no").unwrap();
        std::os::unix::fs::symlink(tmp.path().join("secret"), root.join("link")).unwrap();
        assert_eq!(resolve(&root, "/view/"), Some(root.join("view/index.html")));
        assert_eq!(resolve(&root, "/a%20b.mp4?t=1"), Some(root.join("a b.mp4")));
        for bad in ["/../secret", "/view/../../secret", "/%2e%2e/secret", "/link", "/missing", "/%zz"] {
            assert_eq!(resolve(&root, bad), None, "{bad}");
        }
        assert_eq!(percent_decode(&percent_encode("task00 trial/ä")).as_deref(), Some("task00 trial/ä"));
    }

    #[test]
    fn the_root_holds_the_page_and_every_run() {
        let tmp = tempfile::tempdir().unwrap();
        let base = std::fs::canonicalize(tmp.path()).unwrap();
        for d in ["runs/a", "runs/b", "out"] {
            std::fs::create_dir_all(base.join(d)).unwrap();
        }
        assert_eq!(common_root(&[base.join("out"), base.join("runs/a"), base.join("runs/b")]).unwrap(), base);
        assert_eq!(common_root(&[base.join("runs/a"), base.join("runs/b")]).unwrap(), base.join("runs"));
    }
}
