//! MAVLink FTP on the GCS link: the vehicle's storage directory (`sitl --storage DIR`, PX4's
//! SD card / SITL rootfs) served by the `mavftp` server.
//!
//! Only the GCS link serves it (PX4 runs one server per MAVLink instance; the policy link
//! carries the autopilot's control loop, not files). Requests are addressed as PX4's
//! `MavlinkFTP::handle_message` checks them: our system and component or 0. Burst frames are
//! sent from the wall-clock work, [`BURST_FRAMES_PER_TURN`] at most per
//! [`BURST_PERIOD_US`], never all at once: PX4 paces its bursts by the free space of the link's
//! send buffer (`MavlinkFTP::send`).

use std::path::{Path, PathBuf};

use mavlink::dialects::common::*;

use super::{COMP_ID, Link, Vehicle};

/// Burst frames per burst turn, and the wall time between turns: 8 frames of 239 data bytes
/// per millisecond are ~2.1 MB/s, below the 4 MB/s PX4 SITL gives its GCS link (`mavlink start
/// -r 4000000` in `ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`) and few enough that a
/// client's socket buffer keeps up.
pub const BURST_FRAMES_PER_TURN: usize = 8;
pub const BURST_PERIOD_US: u64 = 1_000;

impl Vehicle {
    /// Serves `root` (created if missing) over MAVLink FTP on the GCS link and advertises
    /// MAV_PROTOCOL_CAPABILITY_FTP. Returns the canonical root.
    pub fn enable_ftp(&mut self, root: &Path) -> Result<PathBuf, mavftp::Error> {
        let server = mavftp::Server::new(mavftp::Config::new(root, self.sysid, COMP_ID))?;
        let dir = server.root().to_path_buf();
        self.ftp = Some(server);
        Ok(dir)
    }

    /// Whether FTP is served (AUTOPILOT_VERSION's capability bit).
    pub fn ftp_enabled(&self) -> bool {
        self.ftp.is_some()
    }

    /// The FTP server's counters, if it runs.
    pub fn ftp_stats(&self) -> Option<mavftp::Stats> {
        self.ftp.as_ref().map(|f| f.stats())
    }

    pub(super) fn handle_ftp(
        &mut self,
        wall_us: u64,
        sys: u8,
        comp: u8,
        m: &FILE_TRANSFER_PROTOCOL_DATA,
    ) {
        let Some(ftp) = self.ftp.as_mut() else {
            return;
        };
        let req = mavftp::Request {
            from_system: sys,
            from_component: comp,
            target_network: m.target_network,
            target_system: m.target_system,
            target_component: m.target_component,
            payload: &m.payload,
        };
        if ftp.handle(wall_us / 1000, &req) {
            // A CRC job or a burst may have work at once.
            ftp.poll(wall_us / 1000, 0);
            self.drain_ftp();
        }
    }

    /// Wall-clock work: idle sessions, CRC work, the paced burst frames (and the log
    /// download's, which shares the turns and the link with them).
    pub(super) fn ftp_wall_time(&mut self, wall_us: u64) {
        let turn = wall_us >= self.next_ftp_burst_us;
        if turn {
            self.next_ftp_burst_us = wall_us + BURST_PERIOD_US;
        }
        if let Some(ftp) = self.ftp.as_mut() {
            ftp.poll(wall_us / 1000, if turn { BURST_FRAMES_PER_TURN } else { 0 });
            self.drain_ftp();
        }
        self.log_wall_time(turn);
    }

    /// When the FTP server or the log download next has work (a burst, a CRC job, a listing or
    /// a download under way).
    pub(super) fn ftp_deadline_us(&self) -> Option<u64> {
        let ftp = self.ftp.as_ref().is_some_and(|f| f.busy());
        let logs = self.flight_log.as_ref().is_some_and(|l| l.busy());
        (ftp || logs).then_some(self.next_ftp_burst_us)
    }

    fn drain_ftp(&mut self) {
        while let Some(r) = self.ftp.as_mut().and_then(|f| f.poll_transmit()) {
            self.send(
                Link::Gcs,
                MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                    target_network: 0,
                    target_system: r.target_system,
                    target_component: r.target_component,
                    payload: r.payload,
                }),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sitl-ftp-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn request(seq: u16, opcode: u8, offset: u32, data: &[u8], target: (u8, u8)) -> MavMessage {
        let h = mavftp::Header {
            seq,
            opcode,
            offset,
            ..mavftp::Header::default()
        };
        MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: target.0,
            target_component: target.1,
            payload: mavftp::Payload::new(h, data).to_bytes(),
        })
    }

    fn replies(s: &mut Sim) -> Vec<(FILE_TRANSFER_PROTOCOL_DATA, mavftp::Payload)> {
        s.gcs_rx
            .drain(..)
            .filter_map(|m| match m {
                MavMessage::FILE_TRANSFER_PROTOCOL(f) => {
                    let p = mavftp::Payload::parse(&f.payload);
                    Some((f, p))
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn serves_the_storage_to_the_ground_station_that_asks_us() {
        let dir = scratch("serve");
        let mut s = Sim::new();
        assert!(!s.v.ftp_enabled());
        s.v.enable_ftp(&dir).unwrap();
        std::fs::write(dir.join("hello.txt"), b"hello").unwrap();
        // For another system or component: not ours, no answer.
        s.gcs(request(1, mavftp::op::LIST_DIRECTORY, 0, b"/", (2, 1)));
        s.gcs(request(2, mavftp::op::LIST_DIRECTORY, 0, b"/", (1, 191)));
        assert!(replies(&mut s).is_empty());
        s.gcs(request(3, mavftp::op::LIST_DIRECTORY, 0, b"/", (1, 1)));
        let r = replies(&mut s);
        assert_eq!(r.len(), 1);
        let (f, p) = &r[0];
        assert_eq!((f.target_system, f.target_component), (GCS_SYS, GCS_COMP));
        assert_eq!(p.header.seq, 4);
        assert_eq!(p.data(), b"Fhello.txt\t5\0");
        // AUTOPILOT_VERSION says FTP.
        s.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0., 0., 0., 0., 0., 0.],
        );
        let caps = s.gcs_rx.iter().find_map(|m| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.capabilities),
            _ => None,
        });
        assert!(
            caps.unwrap()
                .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_FTP)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_burst_goes_out_paced_by_wall_time() {
        let dir = scratch("burst");
        let mut s = Sim::new();
        s.v.enable_ftp(&dir).unwrap();
        std::fs::write(dir.join("big"), vec![5u8; 20_000]).unwrap();
        s.gcs(request(1, mavftp::op::OPEN_FILE_RO, 0, b"/big", (1, 1)));
        let session = replies(&mut s)[0].1.header.session;
        let mut burst = request(3, mavftp::op::BURST_READ_FILE, 0, &[], (1, 1));
        if let MavMessage::FILE_TRANSFER_PROTOCOL(f) = &mut burst {
            f.payload[2] = session;
        }
        s.gcs(burst);
        // 20 000 bytes are 84 frames and an EOF: never more than one turn's worth per wall
        // time step, and a turn only every BURST_PERIOD_US.
        let mut frames = 0;
        let mut turns = 0;
        loop {
            s.v.handle_wall_time(s.wall_us);
            s.v.handle_wall_time(s.wall_us); // same instant: no second turn
            s.collect();
            let n = replies(&mut s).len();
            assert!(n <= BURST_FRAMES_PER_TURN, "{n} frames in one turn");
            frames += n;
            turns += 1;
            s.wall_us += BURST_PERIOD_US;
            assert!(turns < 100);
            if s.v.ftp_deadline_us().is_none() {
                break;
            }
        }
        assert_eq!(frames, 84 + 1);
        assert!(turns >= 85 / BURST_FRAMES_PER_TURN);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
