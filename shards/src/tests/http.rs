//! Reading a shard root over plain HTTP range requests (what `https://storage.googleapis.com/…` and the
//! RAIL Bridge server offer), against a tiny loopback server written for this test.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::Arc;

use super::{episode, info};
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::reader::ShardReader;
use crate::storage::Location;
use crate::writer::{ShardWriter, WriterOptions};

/// Serves `files` (path → bytes) with HEAD, GET and `Range: bytes=a-b`; anything else is 405.
fn serve(files: HashMap<String, Vec<u8>>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let files = Arc::new(files);
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(stream) = stream else { continue };
            let files = files.clone();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut line = String::new();
                if reader.read_line(&mut line).is_err() {
                    return;
                }
                let mut parts = line.split_whitespace();
                let (method, path) = (parts.next().unwrap_or("").to_string(), parts.next().unwrap_or("").to_string());
                let mut range = None;
                loop {
                    let mut h = String::new();
                    if reader.read_line(&mut h).unwrap_or(0) == 0 || h == "\r\n" {
                        break;
                    }
                    if let Some(v) = h.to_ascii_lowercase().strip_prefix("range: bytes=") {
                        let (a, b) = v.trim().split_once('-').unwrap();
                        range = Some((a.parse::<usize>().unwrap(), b.parse::<usize>().unwrap()));
                    }
                }
                let mut out = stream;
                let Some(body) = files.get(path.trim_start_matches('/')) else {
                    let _ = out.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
                    return;
                };
                if method != "GET" && method != "HEAD" {
                    let _ = out.write_all(b"HTTP/1.1 405 Method Not Allowed\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
                    return;
                }
                let (status, slice, extra) = match range {
                    Some((a, b)) => {
                        let b = b.min(body.len() - 1);
                        ("206 Partial Content", &body[a..=b], format!("Content-Range: bytes {a}-{b}/{}\r\n", body.len()))
                    }
                    None => ("200 OK", &body[..], String::new()),
                };
                let head = format!("HTTP/1.1 {status}\r\nContent-Length: {}\r\nAccept-Ranges: bytes\r\n{extra}Connection: close\r\n\r\n", slice.len());
                let _ = out.write_all(head.as_bytes());
                if method == "GET" {
                    let _ = out.write_all(slice);
                }
            });
        }
    });
    format!("http://{addr}")
}

#[test]
fn a_root_reads_and_verifies_over_http_ranges() {
    let dir = tempfile::tempdir().unwrap();
    let local = Location::local(dir.path()).unwrap();
    let rel = "bridge_dataset/train/bridge_dataset-train-00000-of-00001.parquet";
    let eps: Vec<_> = (0..4).map(|i| episode("bridge_dataset", i, 3 + i as usize)).collect();
    let mut w = ShardWriter::create(&local, rel, info("bridge_dataset"), WriterOptions::default()).unwrap();
    for e in &eps {
        w.write_episode(e).unwrap();
    }
    let entry = w.finish().unwrap();
    Manifest::from_done_records(&local).unwrap().write(&local, MANIFEST_FILE).unwrap();

    let files: HashMap<String, Vec<u8>> = local.list("").unwrap().into_iter().map(|o| (format!("root/{}", o.path), local.get(&o.path).unwrap().to_vec())).collect();
    let base = serve(files);
    let http = Location::parse(&format!("{base}/root")).unwrap();

    let m = Manifest::read(&http, MANIFEST_FILE).unwrap();
    assert_eq!(m.datasets["bridge_dataset"].shards, vec![entry.clone()]);
    let r = ShardReader::open(&http, rel).unwrap();
    assert_eq!(r.read_all_episodes().unwrap(), eps);
    let before = http.io_stats();
    let b = r.read_rows(entry.episode_rows(2).unwrap(), &["observation.images.image_1"]).unwrap();
    assert_eq!(b.num_rows(), 5);
    assert!(http.io_stats().bytes - before.bytes < entry.bytes / 2, "a selective read fetches part of the file");
    assert!(matches!(http.size("nope.json"), Err(crate::Error::NotFound { .. })));

    // verify re-reads everything over HTTP; listing (WebDAV) is unavailable and simply skipped.
    let report = crate::tools::verify(&http).unwrap();
    assert!(report.ok(), "{:?}", report.problems);
    assert_eq!(report.frames, entry.frames);
}
