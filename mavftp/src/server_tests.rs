//! The server driven as a client would drive it, on a scratch directory.

use super::*;
use std::sync::atomic::{AtomicU32, Ordering};

const GCS: (u8, u8) = (255, 190);

/// A fresh directory under the system's temp dir, removed when dropped.
pub(crate) struct Scratch(pub PathBuf);

impl Scratch {
    pub(crate) fn new(tag: &str) -> Scratch {
        static N: AtomicU32 = AtomicU32::new(0);
        let d = std::env::temp_dir().join(format!(
            "mavftp-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

struct Client {
    server: Server,
    seq: u16,
    now_ms: u64,
    from: (u8, u8),
}

impl Client {
    fn new(root: &Path) -> Client {
        Client {
            server: Server::new(Config::new(root, 1, 1)).unwrap(),
            seq: 0,
            now_ms: 0,
            from: GCS,
        }
    }

    fn raw(&mut self, h: Header, data: &[u8]) -> Vec<Payload> {
        // A request without data may still carry a size (ReadFile's, BurstReadFile's).
        let mut p = Payload::new(h, data);
        if data.is_empty() {
            p.header.size = h.size;
        }
        let bytes = p.to_bytes();
        assert!(self.server.handle(
            self.now_ms,
            &Request {
                from_system: self.from.0,
                from_component: self.from.1,
                target_network: 0,
                target_system: 1,
                target_component: 1,
                payload: &bytes,
            }
        ));
        self.server.poll(self.now_ms, 1000);
        let mut out = Vec::new();
        while let Some(r) = self.server.poll_transmit() {
            assert_eq!((r.target_system, r.target_component), self.from);
            out.push(r.decoded());
        }
        out
    }

    /// One request, one answer (the header checks every answer must pass).
    fn req(&mut self, opcode: u8, session: u8, offset: u32, size: u8, data: &[u8]) -> Payload {
        self.seq = self.seq.wrapping_add(1);
        let h = Header {
            seq: self.seq,
            session,
            opcode,
            size,
            offset,
            ..Header::default()
        };
        let mut out = self.raw(h, data);
        assert_eq!(out.len(), 1, "{out:?}");
        let r = out.pop().unwrap();
        assert_eq!(r.header.seq, self.seq.wrapping_add(1));
        assert_eq!(r.header.req_opcode, opcode);
        r
    }

    fn path(&mut self, opcode: u8, path: &str) -> Payload {
        self.req(opcode, 0, 0, 0, path.as_bytes())
    }
}

fn is_ack(p: &Payload) -> bool {
    p.header.opcode == op::ACK
}

fn nak(p: &Payload) -> Option<NakCode> {
    if p.header.opcode != op::NAK {
        return None;
    }
    use NakCode::*;
    [
        Fail,
        FailErrno,
        InvalidDataSize,
        InvalidSession,
        NoSessionsAvailable,
        Eof,
        UnknownCommand,
        FileExists,
        FileProtected,
        FileNotFound,
    ]
    .into_iter()
    .find(|c| *c as u8 == p.data()[0])
}

fn u32_of(p: &Payload) -> u32 {
    u32::from_le_bytes(p.data()[..4].try_into().unwrap())
}

fn upload(c: &mut Client, path: &str, content: &[u8]) {
    let open = c.path(op::CREATE_FILE, path);
    assert!(is_ack(&open), "{open:?}");
    let s = open.header.session;
    for (i, chunk) in content.chunks(MAX_DATA_LEN).enumerate() {
        let w = c.req(op::WRITE_FILE, s, (i * MAX_DATA_LEN) as u32, 0, chunk);
        assert!(is_ack(&w));
        assert_eq!(u32_of(&w) as usize, chunk.len());
    }
    assert!(is_ack(&c.req(op::TERMINATE_SESSION, s, 0, 0, &[])));
}

fn list(c: &mut Client, path: &str) -> Vec<String> {
    let mut entries = Vec::new();
    loop {
        let r = c.req(
            op::LIST_DIRECTORY,
            0,
            entries.len() as u32,
            0,
            path.as_bytes(),
        );
        if nak(&r) == Some(NakCode::Eof) {
            return entries;
        }
        assert!(is_ack(&r), "{r:?}");
        for e in r.data().split(|&b| b == 0).filter(|e| !e.is_empty()) {
            entries.push(String::from_utf8(e.to_vec()).unwrap());
        }
    }
}

fn content(n: usize) -> Vec<u8> {
    (0..n).map(|i| (i * 31 + i / 256) as u8).collect()
}

#[test]
fn upload_list_read_crc_rename_remove() {
    let d = Scratch::new("basic");
    let mut c = Client::new(&d.0);
    let data = content(1000);
    assert!(is_ack(&c.path(op::CREATE_DIRECTORY, "/policies")));
    upload(&mut c, "/policies/a.onnx", &data);
    assert_eq!(fs::read(d.0.join("policies/a.onnx")).unwrap(), data);
    assert_eq!(list(&mut c, "/policies"), vec!["Fa.onnx\t1000"]);
    assert_eq!(list(&mut c, "/"), vec!["Dpolicies"]);

    // Read it back with ReadFile.
    let open = c.path(op::OPEN_FILE_RO, "policies/a.onnx");
    assert!(is_ack(&open));
    assert_eq!(u32_of(&open), 1000);
    let s = open.header.session;
    let mut got = Vec::new();
    loop {
        let r = c.req(op::READ_FILE, s, got.len() as u32, 200, &[]);
        if nak(&r) == Some(NakCode::Eof) {
            break;
        }
        assert!(r.data().len() <= 200);
        got.extend_from_slice(r.data());
    }
    assert_eq!(got, data);
    assert!(is_ack(&c.req(op::TERMINATE_SESSION, s, 0, 0, &[])));
    // The session is gone.
    assert_eq!(
        nak(&c.req(op::READ_FILE, s, 0, 0, &[])),
        Some(NakCode::InvalidSession)
    );

    // CRC32 as MAVProxy computes it.
    let crc = c.path(op::CALC_FILE_CRC32, "/policies/a.onnx");
    assert_eq!(u32_of(&crc), crc32::update(0, &data));

    assert!(is_ack(&c.req(
        op::RENAME,
        0,
        0,
        0,
        b"/policies/a.onnx\0/policies/b.onnx"
    )));
    assert!(d.0.join("policies/b.onnx").exists());
    assert_eq!(
        nak(&c.path(op::OPEN_FILE_RO, "/policies/a.onnx")),
        Some(NakCode::FileNotFound)
    );
    // Truncate, then remove the file and its directory.
    let mut t = c.req(op::TRUNCATE_FILE, 0, 10, 0, b"/policies/b.onnx");
    assert!(is_ack(&t), "{t:?}");
    assert_eq!(fs::read(d.0.join("policies/b.onnx")).unwrap(), data[..10]);
    assert_eq!(
        nak(&c.path(op::REMOVE_DIRECTORY, "/policies")),
        Some(NakCode::FailErrno),
        "not empty"
    );
    assert!(is_ack(&c.path(op::REMOVE_FILE, "/policies/b.onnx")));
    assert!(is_ack(&c.path(op::REMOVE_DIRECTORY, "/policies")));
    t = c.path(op::REMOVE_FILE, "/policies/b.onnx");
    assert_eq!(nak(&t), Some(NakCode::FileNotFound));
    assert_eq!(
        nak(&c.path(op::CREATE_DIRECTORY, "/")),
        Some(NakCode::FileProtected)
    );
    assert_eq!(list(&mut c, "/"), Vec::<String>::new());
}

#[test]
fn burst_read_streams_the_file_in_chunks_and_ends_with_eof() {
    let d = Scratch::new("burst");
    let data = content(80_000);
    fs::write(d.0.join("log.ulg"), &data).unwrap();
    let mut c = Client::new(&d.0);
    let open = c.path(op::OPEN_FILE_RO, "/log.ulg");
    let s = open.header.session;
    let mut got = vec![0u8; data.len()];
    let mut offset = 0u32;
    let mut bursts = 0;
    let mut eof = false;
    while !eof {
        bursts += 1;
        c.seq = c.seq.wrapping_add(1);
        let h = Header {
            seq: c.seq,
            session: s,
            opcode: op::BURST_READ_FILE,
            offset,
            ..Header::default()
        };
        // Nothing is sent when the request arrives: the frames come from `poll`, a bounded
        // number per call.
        let bytes = Payload::new(h, &[]).to_bytes();
        let r = Request {
            from_system: GCS.0,
            from_component: GCS.1,
            target_network: 0,
            target_system: 1,
            target_component: 1,
            payload: &bytes,
        };
        assert!(c.server.handle(0, &r));
        assert!(c.server.poll_transmit().is_none());
        let mut frames = Vec::new();
        loop {
            c.server.poll(0, 3);
            let mut n = 0;
            while let Some(f) = c.server.poll_transmit() {
                frames.push(f.decoded());
                n += 1;
            }
            assert!(n <= 3);
            if frames.last().is_some_and(|f| f.header.burst_complete == 1) {
                break;
            }
        }
        let mut seq = c.seq;
        for f in &frames {
            seq = seq.wrapping_add(1);
            assert_eq!(f.header.seq, seq);
            assert_eq!(f.header.req_opcode, op::BURST_READ_FILE);
            if f.header.opcode == op::NAK {
                assert_eq!(nak(f), Some(NakCode::Eof));
                eof = true;
                continue;
            }
            let o = f.header.offset as usize;
            got[o..o + f.data().len()].copy_from_slice(f.data());
            offset = (o + f.data().len()) as u32;
        }
        c.seq = seq;
        assert!(!c.server.busy());
    }
    assert_eq!(got, data);
    // 80 000 bytes in bursts of at least 35 000: three bursts, the last ending at EOF.
    assert_eq!(bursts, 3);
}

#[test]
fn a_repeated_request_gets_the_same_answer_without_acting_twice() {
    let d = Scratch::new("resend");
    let mut c = Client::new(&d.0);
    let open = c.path(op::CREATE_FILE, "/f");
    let s = open.header.session;
    c.seq += 1;
    let h = Header {
        seq: c.seq,
        session: s,
        opcode: op::WRITE_FILE,
        offset: 0,
        ..Header::default()
    };
    let first = c.raw(h, b"abc");
    // The answer was lost: the client sends the same request again.
    let again = c.raw(h, b"abc");
    assert_eq!(first, again);
    assert_eq!(c.server.stats().resent, 1);
    // A resent CreateDirectory is not a FileExists.
    c.seq += 1;
    let h = Header {
        seq: c.seq,
        opcode: op::CREATE_DIRECTORY,
        ..Header::default()
    };
    let first = c.raw(h, b"/dir");
    let again = c.raw(h, b"/dir");
    assert!(is_ack(&first[0]));
    assert_eq!(first, again);
}

#[test]
fn sessions_are_bounded_owned_and_closed_when_idle() {
    let d = Scratch::new("sessions");
    fs::write(d.0.join("f"), b"x").unwrap();
    let mut c = Client::new(&d.0);
    let ids: Vec<u8> = (0..DEFAULT_MAX_SESSIONS)
        .map(|_| c.path(op::OPEN_FILE_RO, "/f").header.session)
        .collect();
    assert_eq!(ids, vec![0, 1, 2]);
    assert_eq!(
        nak(&c.path(op::OPEN_FILE_RO, "/f")),
        Some(NakCode::NoSessionsAvailable)
    );
    // Another client cannot use or close ours.
    c.from = (42, 1);
    assert_eq!(
        nak(&c.req(op::READ_FILE, 0, 0, 0, &[])),
        Some(NakCode::InvalidSession)
    );
    assert_eq!(
        nak(&c.req(op::TERMINATE_SESSION, 1, 0, 0, &[])),
        Some(NakCode::InvalidSession)
    );
    c.from = GCS;
    // Idle for longer than PX4's 30 s: all closed.
    c.now_ms += SESSION_IDLE_MS + 1;
    c.server.poll(c.now_ms, 0);
    assert_eq!(c.server.sessions(), 0);
    assert!(is_ack(&c.path(op::OPEN_FILE_RO, "/f")));
    assert!(is_ack(&c.req(op::RESET_SESSIONS, 0, 0, 0, &[])));
    assert_eq!(c.server.sessions(), 0);
}

#[test]
fn requests_for_another_system_or_component_are_not_ours() {
    let d = Scratch::new("target");
    let mut s = Server::new(Config::new(&d.0, 1, 1)).unwrap();
    let bytes = Payload::new(
        Header {
            opcode: op::LIST_DIRECTORY,
            ..Header::default()
        },
        b"/",
    )
    .to_bytes();
    let mut r = Request {
        from_system: 255,
        from_component: 0,
        target_network: 0,
        target_system: 2,
        target_component: 1,
        payload: &bytes,
    };
    assert!(!s.handle(0, &r));
    r.target_system = 1;
    r.target_component = 191;
    assert!(!s.handle(0, &r));
    r.target_component = 1;
    r.target_network = 3;
    assert!(!s.handle(0, &r));
    r.target_network = 0;
    assert!(s.handle(0, &r));
    r.target_system = 0;
    r.target_component = 0;
    assert!(s.handle(0, &r), "broadcast");
    assert_eq!(s.stats().requests, 2);
}

#[test]
fn no_path_leaves_the_root() {
    let outer = Scratch::new("escape");
    let root = outer.0.join("root");
    fs::create_dir_all(root.join("sub")).unwrap();
    fs::write(outer.0.join("secret"), b"secret").unwrap();
    let mut c = Client::new(&root);
    for p in [
        "..",
        "../secret",
        "/../secret",
        "sub/../../secret",
        "sub/..",
        "./../secret",
    ] {
        assert_eq!(
            nak(&c.path(op::OPEN_FILE_RO, p)),
            Some(NakCode::FileProtected),
            "{p}"
        );
        assert_eq!(
            nak(&c.path(op::CREATE_FILE, p)),
            Some(NakCode::FileProtected),
            "{p}"
        );
        assert_eq!(
            nak(&c.path(op::LIST_DIRECTORY, p)),
            Some(NakCode::FileProtected),
            "{p}"
        );
    }
    // An absolute path is a path in the root (as PX4 prepends its root).
    assert_eq!(
        nak(&c.path(op::OPEN_FILE_RO, "/secret")),
        Some(NakCode::FileNotFound)
    );
    assert!(is_ack(&c.path(op::CREATE_FILE, "/etc_passwd")));
    assert!(root.join("etc_passwd").exists());
    assert!(is_ack(&c.req(op::RESET_SESSIONS, 0, 0, 0, &[])));
    // `..hidden` is a name, not a parent.
    assert!(is_ack(&c.path(op::CREATE_DIRECTORY, "/..hidden")));
    assert!(root.join("..hidden").is_dir());
    // A rename out of the root, or of the root itself, is refused.
    assert_eq!(
        nak(&c.req(op::RENAME, 0, 0, 0, b"/etc_passwd\0../moved")),
        Some(NakCode::FileProtected)
    );
    assert_eq!(
        nak(&c.req(op::RENAME, 0, 0, 0, b"/\0/x")),
        Some(NakCode::FileProtected)
    );
    assert_eq!(
        nak(&c.path(op::REMOVE_DIRECTORY, "/")),
        Some(NakCode::FileProtected)
    );
    // Not UTF-8: refused.
    assert_eq!(
        nak(&c.req(op::OPEN_FILE_RO, 0, 0, 0, b"\xff\xfe")),
        Some(NakCode::Fail)
    );
    assert_eq!(fs::read(outer.0.join("secret")).unwrap(), b"secret");
    assert!(!outer.0.join("moved").exists());
}

#[cfg(unix)]
#[test]
fn symbolic_links_out_of_the_root_are_refused_and_links_inside_followed() {
    use std::os::unix::fs::symlink;
    let outer = Scratch::new("links");
    let root = outer.0.join("root");
    fs::create_dir_all(root.join("inside")).unwrap();
    fs::create_dir_all(outer.0.join("outside")).unwrap();
    fs::write(outer.0.join("outside/secret"), b"secret").unwrap();
    fs::write(root.join("inside/ok"), b"ok").unwrap();
    symlink(outer.0.join("outside"), root.join("out")).unwrap();
    symlink(outer.0.join("outside/secret"), root.join("secret")).unwrap();
    symlink(outer.0.join("outside/new"), root.join("dangling")).unwrap();
    symlink(root.join("inside/ok"), root.join("ok_link")).unwrap();
    let mut c = Client::new(&root);
    for p in ["/out/secret", "/secret", "/out", "/dangling"] {
        assert_eq!(
            nak(&c.path(op::OPEN_FILE_RO, p)),
            Some(NakCode::FileProtected),
            "{p}"
        );
    }
    // Writing through a link out of the root (to a new file or through a dangling link).
    for p in ["/out/new", "/dangling", "/secret"] {
        assert_eq!(
            nak(&c.path(op::CREATE_FILE, p)),
            Some(NakCode::FileProtected),
            "{p}"
        );
    }
    assert_eq!(
        nak(&c.path(op::LIST_DIRECTORY, "/out")),
        Some(NakCode::FileProtected)
    );
    assert_eq!(
        nak(&c.path(op::CALC_FILE_CRC32, "/secret")),
        Some(NakCode::FileProtected)
    );
    assert_eq!(
        nak(&c.path(op::REMOVE_FILE, "/out/secret")),
        Some(NakCode::FileProtected)
    );
    assert!(!outer.0.join("outside/new").exists());
    assert!(outer.0.join("outside/secret").exists());
    // A link inside the root is followed; links are listed as skip entries.
    let open = c.path(op::OPEN_FILE_RO, "/ok_link");
    assert!(is_ack(&open));
    assert_eq!(u32_of(&open), 2);
    let mut l = list(&mut c, "/");
    l.sort();
    assert_eq!(l, vec!["Dinside", "S", "S", "S", "S"]);
}

#[test]
fn sizes_are_checked() {
    let d = Scratch::new("sizes");
    let mut cfg = Config::new(&d.0, 1, 1);
    cfg.max_file_bytes = 1000;
    let mut c = Client {
        server: Server::new(cfg).unwrap(),
        seq: 0,
        now_ms: 0,
        from: GCS,
    };
    // A size past the payload.
    c.seq += 1;
    let mut h = Header {
        seq: c.seq,
        opcode: op::LIST_DIRECTORY,
        ..Header::default()
    };
    h.size = 240;
    let mut bytes = Payload::new(h, b"/").to_bytes();
    bytes[4] = 240;
    let r = Request {
        from_system: GCS.0,
        from_component: GCS.1,
        target_network: 0,
        target_system: 1,
        target_component: 1,
        payload: &bytes,
    };
    assert!(c.server.handle(0, &r));
    let reply = c.server.poll_transmit().unwrap().decoded();
    assert_eq!(nak(&reply), Some(NakCode::InvalidDataSize));
    // A write past the largest file.
    let s = c.path(op::CREATE_FILE, "/f").header.session;
    let w = c.req(op::WRITE_FILE, s, 990, 0, &[1u8; 20]);
    assert_eq!(nak(&w), Some(NakCode::FailErrno));
    assert_eq!(w.data()[1], errno::EFBIG);
    assert!(is_ack(&c.req(op::WRITE_FILE, s, 980, 0, &[1u8; 20])));
    let t = c.req(op::TRUNCATE_FILE, 0, 1001, 0, b"/f");
    assert_eq!(nak(&t), Some(NakCode::FailErrno));
    assert_eq!(fs::metadata(d.0.join("f")).unwrap().len(), 1000);
    // Unknown opcodes.
    assert_eq!(nak(&c.req(77, 0, 0, 0, &[])), Some(NakCode::UnknownCommand));
    // A rename without a new name.
    assert_eq!(
        nak(&c.req(op::RENAME, 0, 0, 0, b"/f\0")),
        Some(NakCode::FailErrno)
    );
}

#[test]
fn list_directory_pages_and_with_time() {
    let d = Scratch::new("list");
    let mut names: Vec<String> = (0..40).map(|i| format!("file_{i:02}.bin")).collect();
    for n in &names {
        fs::write(d.0.join(n), n.as_bytes()).unwrap();
    }
    fs::write(d.0.join("tab\tname"), b"").unwrap();
    let mut c = Client::new(&d.0);
    let mut got = list(&mut c, "/");
    got.sort();
    let mut want: Vec<String> = names.iter().map(|n| format!("F{n}\t{}", n.len())).collect();
    want.push("S".into());
    want.sort();
    assert_eq!(got, want);
    let r = c.path(op::LIST_DIRECTORY_WITH_TIME, "/");
    let first = String::from_utf8(r.data().split(|&b| b == 0).next().unwrap().to_vec()).unwrap();
    let fields: Vec<&str> = first.split('\t').collect();
    assert!(fields.len() == 3 || first == "S", "{first}");
    // Listing a file, or nothing.
    assert_eq!(
        nak(&c.path(op::LIST_DIRECTORY, "/file_00.bin")),
        Some(NakCode::FileNotFound)
    );
    assert_eq!(
        nak(&c.path(op::LIST_DIRECTORY, "/nope")),
        Some(NakCode::FileNotFound)
    );
    names.clear();
}

#[test]
fn the_mav_log_alias_is_the_log_directory() {
    let d = Scratch::new("alias");
    fs::create_dir_all(d.0.join("log/2026-01-01")).unwrap();
    let mut c = Client::new(&d.0);
    assert_eq!(list(&mut c, "@MAV_LOG"), vec!["D2026-01-01"]);
    assert_eq!(list(&mut c, "@MAV_LOG/"), vec!["D2026-01-01"]);
    // Only as a whole first component.
    assert_eq!(
        nak(&c.path(op::LIST_DIRECTORY, "@MAV_LOGx")),
        Some(NakCode::FileNotFound)
    );
}

#[test]
fn a_large_crc_is_computed_over_several_polls() {
    let d = Scratch::new("crc");
    let data = content(3 * CRC_BYTES_PER_POLL + 17);
    fs::write(d.0.join("big"), &data).unwrap();
    let mut s = Server::new(Config::new(&d.0, 1, 1)).unwrap();
    let bytes = Payload::new(
        Header {
            seq: 9,
            opcode: op::CALC_FILE_CRC32,
            ..Header::default()
        },
        b"/big",
    )
    .to_bytes();
    let r = Request {
        from_system: 255,
        from_component: 0,
        target_network: 0,
        target_system: 1,
        target_component: 1,
        payload: &bytes,
    };
    assert!(s.handle(0, &r));
    let mut polls = 0;
    let reply = loop {
        s.poll(0, 0);
        polls += 1;
        if let Some(r) = s.poll_transmit() {
            break r.decoded();
        }
        // The request sent again while it is computed: no second job, no answer yet.
        assert!(s.handle(0, &r));
    };
    assert_eq!(polls, 4);
    assert_eq!(reply.header.seq, 10);
    assert_eq!(u32_of(&reply), crc32::update(0, &data));
}
