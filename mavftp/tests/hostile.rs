//! Hostile input: random requests, random payloads, random paths. The server must not panic,
//! must answer within the payload, must keep its sessions bounded, and must leave everything
//! outside its root as it was (a sibling directory, and what a link out of the root points to).

use std::fs;
use std::path::{Path, PathBuf};

use mavftp::{Config, HEADER_LEN, Header, MAX_DATA_LEN, PAYLOAD_LEN, Payload, Request, Server, op};
use proptest::prelude::*;

/// Path pieces an attacker would try.
const PIECES: &[&str] = &[
    "..",
    ".",
    "/",
    "a",
    "b",
    "out",
    "@MAV_LOG",
    "log",
    "x.bin",
    "\0",
    "//",
    "\t",
    "é",
    "C:",
    "a\\..\\..",
];

fn path_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(prop::sample::select(PIECES), 0..8).prop_map(|v| {
        let mut s = String::new();
        for p in v {
            s.push_str(p);
            s.push('/');
        }
        s.into_bytes()
    })
}

#[derive(Debug, Clone)]
struct Req {
    header: Header,
    data: Vec<u8>,
    raw: Option<Vec<u8>>,
    from: u8,
    polls: usize,
}

fn req() -> impl Strategy<Value = Req> {
    (
        any::<u16>(),
        0u8..5,
        prop_oneof![0u8..18, any::<u8>()],
        any::<u8>(),
        prop_oneof![Just(0u32), 0u32..4096, any::<u32>()],
        prop_oneof![
            path_bytes(),
            prop::collection::vec(any::<u8>(), 0..MAX_DATA_LEN)
        ],
        prop::option::weighted(0.2, prop::collection::vec(any::<u8>(), 0..300)),
        prop_oneof![Just(255u8), Just(7u8)],
        0usize..4,
    )
        .prop_map(
            |(seq, session, opcode, size, offset, data, raw, from, polls)| Req {
                header: Header {
                    seq,
                    session,
                    opcode,
                    size,
                    offset,
                    ..Header::default()
                },
                data,
                raw,
                from,
                polls,
            },
        )
}

fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let p = e.path();
            let meta = p.symlink_metadata().unwrap();
            if meta.is_dir() {
                stack.push(p.clone());
                out.push((p, Vec::new()));
            } else {
                out.push((p.clone(), fs::read(&p).unwrap_or_default()));
            }
        }
    }
    out.sort();
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn random_requests_never_panic_nor_leave_the_root(reqs in prop::collection::vec(req(), 1..60)) {
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let outer = std::env::temp_dir().join(format!(
            "mavftp-hostile-{}-{}",
            std::process::id(),
            N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&outer);
        let root = outer.join("root");
        let outside = outer.join("outside");
        fs::create_dir_all(root.join("a/b")).unwrap();
        fs::create_dir_all(root.join("log")).unwrap();
        fs::create_dir_all(&outside).unwrap();
        fs::write(outside.join("secret"), b"secret").unwrap();
        fs::write(root.join("a/x.bin"), vec![7u8; 5000]).unwrap();
        #[cfg(unix)]
        std::os::unix::fs::symlink(&outside, root.join("out")).unwrap();
        let before = snapshot(&outside);

        let mut cfg = Config::new(&root, 1, 1);
        cfg.max_file_bytes = 64 * 1024;
        let mut server = Server::new(cfg).unwrap();
        let mut now_ms = 0;
        for r in &reqs {
            let bytes = match &r.raw {
                Some(raw) => raw.clone(),
                None => {
                    let mut p = Payload::new(r.header, &r.data);
                    if r.data.is_empty() {
                        p.header.size = r.header.size;
                    }
                    p.to_bytes().to_vec()
                }
            };
            let ours = server.handle(now_ms, &Request {
                from_system: r.from,
                from_component: 0,
                target_network: 0,
                target_system: 1,
                target_component: 0,
                payload: &bytes,
            });
            prop_assert!(ours);
            for _ in 0..r.polls {
                server.poll(now_ms, 4);
            }
            now_ms += 10;
            prop_assert!(server.sessions() <= mavftp::server::DEFAULT_MAX_SESSIONS);
            let mut frames = 0;
            while let Some(reply) = server.poll_transmit() {
                frames += 1;
                let p = reply.decoded();
                prop_assert!(usize::from(p.header.size) <= MAX_DATA_LEN);
                prop_assert!(p.header.opcode == op::ACK || p.header.opcode == op::NAK);
                prop_assert_eq!(reply.payload.len(), PAYLOAD_LEN);
                // Bytes past `size` are zero (MAVLink 2 trims them).
                prop_assert!(reply.payload[HEADER_LEN + usize::from(p.header.size)..].iter().all(|&b| b == 0));
            }
            // One answer per request, plus at most the burst frames polled.
            prop_assert!(frames <= 2 + 4 * r.polls, "{} frames", frames);
        }
        prop_assert_eq!(snapshot(&outside), before);
        // Nothing new beside the root.
        let mut beside: Vec<_> = fs::read_dir(&outer).unwrap().flatten().map(|e| e.file_name()).collect();
        beside.sort();
        prop_assert_eq!(beside, vec![std::ffi::OsString::from("outside"), "root".into()]);
        let _ = fs::remove_dir_all(&outer);
    }
}
