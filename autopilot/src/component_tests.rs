use super::*;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autopilot-comp-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn component(dir: Option<PathBuf>, links: usize) -> Component {
    Component::new(ComponentConfig {
        sysid: 1,
        policies_dir: dir,
        rate_hz: 100.0,
        lockstep: true,
        policy_name: "uav.onnx".into(),
        policy_crc32: 0xDEAD_BEEF,
        links,
    })
}

fn drain(c: &mut Component) -> Vec<MavMessage> {
    std::iter::from_fn(|| c.poll_transmit()).collect()
}

fn swap(c: &mut Component, p: [f32; 3], comp: u8) {
    c.handle_message(
        0,
        &GCS,
        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            command: SWAP_COMMAND,
            target_system: 1,
            target_component: comp,
            ..Default::default()
        }),
    );
}

fn set_next(c: &mut Component, name: &str) -> Vec<MavMessage> {
    c.handle_message(
        0,
        &GCS,
        &MavMessage::PARAM_EXT_SET(PARAM_EXT_SET_DATA {
            target_system: 1,
            target_component: AUTOPILOT_COMPID,
            param_id: PARAM_POLICY_NEXT.into(),
            param_value: name.into(),
            param_type: MavParamExtType::MAV_PARAM_EXT_TYPE_CUSTOM,
        }),
    );
    drain(c)
}

fn acks(out: &[MavMessage]) -> Vec<(MavResult, u8, i32)> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => {
                assert_eq!((a.target_system, a.target_component), (255, 190));
                Some((a.result, a.progress, a.result_param2))
            }
            _ => None,
        })
        .collect()
}

/// The chunks of the STATUSTEXTs, joined by id.
fn texts(out: &[MavMessage]) -> Vec<String> {
    let mut t: Vec<(u16, String)> = Vec::new();
    for m in out {
        if let MavMessage::STATUSTEXT(s) = m {
            let part = text_of(&s.text);
            match t.iter_mut().find(|(id, _)| s.id != 0 && *id == s.id) {
                Some((_, whole)) => whole.push_str(&part),
                None => t.push((s.id, part)),
            }
        }
    }
    t.into_iter().map(|(_, s)| s).collect()
}

#[test]
fn parameters_are_listed_read_and_refused_when_set() {
    let mut c = component(None, 1);
    c.handle_message(
        0,
        &GCS,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 0,
        }),
    );
    let out = drain(&mut c);
    let names: Vec<String> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(p) => Some(text_of(&p.param_id)),
            _ => None,
        })
        .collect();
    assert_eq!(
        names,
        [
            "AP_RATE_HZ",
            "AP_LOCKSTEP",
            "AP_FAULT_RUN",
            "AP_STALE_MS",
            "AP_POL_CRC",
            "AP_POL_SWAPS"
        ]
    );
    let crc = out.iter().find_map(|m| match m {
        MavMessage::PARAM_VALUE(p) if text_of(&p.param_id) == "AP_POL_CRC" => Some(p.param_value),
        _ => None,
    });
    assert_eq!(crc.unwrap().to_bits(), 0xDEAD_BEEF, "bytewise");
    // Read-only: PARAM_ERROR and the value unchanged.
    c.handle_message(
        0,
        &GCS,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 5.0,
            target_system: 1,
            target_component: AUTOPILOT_COMPID,
            param_id: "AP_RATE_HZ".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    let out = drain(&mut c);
    assert!(matches!(&out[0], MavMessage::PARAM_ERROR(e)
        if e.error == MavParamError::MAV_PARAM_ERROR_READ_ONLY && (e.target_system, e.target_component) == (255, 190)));
    assert!(matches!(&out[1], MavMessage::PARAM_VALUE(p) if p.param_value == 100.0));
    // A broadcast read of a parameter we do not have: the others' to answer.
    c.handle_message(
        0,
        &GCS,
        &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 0,
            param_id: "MPC_XY_CRUISE".into(),
        }),
    );
    assert!(drain(&mut c).is_empty());
    // Not for us at all (the flight controller's): ignored.
    c.handle_message(
        0,
        &GCS,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    assert!(drain(&mut c).is_empty());
    assert_eq!(c.stats().ignored, 2);
}

#[test]
fn commands_addressed_to_us_are_always_acknowledged_broadcasts_only_when_ours() {
    let mut c = component(None, 1);
    let arm = |comp| {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: comp,
            ..Default::default()
        })
    };
    c.handle_message(0, &GCS, &arm(0));
    assert!(drain(&mut c).is_empty());
    c.handle_message(0, &GCS, &arm(AUTOPILOT_COMPID));
    assert_eq!(
        acks(&drain(&mut c)),
        [(MavResult::MAV_RESULT_UNSUPPORTED, 0, 0)]
    );
    // The swap as a broadcast is ours: refused here (no policies directory), with a reason.
    swap(&mut c, [0.0; 3], 0);
    let out = drain(&mut c);
    assert_eq!(
        acks(&out),
        [(MavResult::MAV_RESULT_DENIED, 0, Stage::File as i32)]
    );
    assert!(
        texts(&out)[0].contains("no policies directory"),
        "{:?}",
        texts(&out)
    );
}

#[test]
fn a_swap_is_asked_for_by_name_and_crc_then_acknowledged_with_progress() {
    let d = scratch("swap");
    std::fs::write(d.join("next.onnx"), b"model").unwrap();
    let mut c = component(Some(d.clone()), 1);
    // Names that are not plain file names are refused at once.
    for bad in ["", "../uav.onnx", "a/b.onnx"] {
        let out = set_next(&mut c, bad);
        assert!(
            matches!(&out[0], MavMessage::PARAM_EXT_ACK(a)
            if a.param_result == ParamAck::PARAM_ACK_VALUE_UNSUPPORTED),
            "{bad:?}: {out:?}"
        );
    }
    // Nothing set yet: denied.
    swap(&mut c, [0.0; 3], AUTOPILOT_COMPID);
    assert_eq!(acks(&drain(&mut c))[0].0, MavResult::MAV_RESULT_DENIED);
    let out = set_next(&mut c, "missing.onnx");
    assert!(
        matches!(&out[0], MavMessage::PARAM_EXT_ACK(a) if a.param_result == ParamAck::PARAM_ACK_ACCEPTED)
    );
    swap(&mut c, [0.0; 3], AUTOPILOT_COMPID);
    let out = drain(&mut c);
    assert_eq!(acks(&out)[0].0, MavResult::MAV_RESULT_DENIED);
    assert!(texts(&out)[0].contains("no such file"), "{:?}", texts(&out));
    // A CRC that is not two 16-bit halves: denied.
    set_next(&mut c, "next.onnx");
    swap(&mut c, [1.0, 70_000.0, 0.0], AUTOPILOT_COMPID);
    assert_eq!(acks(&drain(&mut c))[0].0, MavResult::MAV_RESULT_DENIED);
    assert!(c.poll_swap().is_none());
    // The real thing: IN_PROGRESS, and a request for the driver with the CRC joined.
    swap(
        &mut c,
        [1.0, 0x1234 as f32, 0xABCD as f32],
        AUTOPILOT_COMPID,
    );
    assert_eq!(
        acks(&drain(&mut c)),
        [(MavResult::MAV_RESULT_IN_PROGRESS, 0, 0)]
    );
    let req = c.poll_swap().unwrap();
    assert_eq!(req.name, "next.onnx");
    assert_eq!(req.expect_crc32, Some(0x1234_ABCD));
    assert!(req.path.ends_with("next.onnx"));
    // A second one while it runs: temporarily rejected.
    swap(&mut c, [0.0; 3], AUTOPILOT_COMPID);
    assert_eq!(
        acks(&drain(&mut c))[0].0,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    c.swap_progress(50);
    assert_eq!(
        acks(&drain(&mut c)),
        [(MavResult::MAV_RESULT_IN_PROGRESS, 50, 0)]
    );
    c.swap_done("next.onnx", 0x1234_ABCD, 77);
    let out = drain(&mut c);
    assert_eq!(acks(&out), [(MavResult::MAV_RESULT_ACCEPTED, 100, 0)]);
    assert!(
        texts(&out)[0].contains("next.onnx flying from tick 77"),
        "{:?}",
        texts(&out)
    );
    // The name parameter changed, and it is announced.
    assert!(
        out.iter()
            .any(|m| matches!(m, MavMessage::PARAM_EXT_VALUE(v)
        if text_of(&v.param_id) == PARAM_POLICY && text_of(&v.param_value) == "next.onnx"))
    );
    assert_eq!(c.policy_name(), "next.onnx");
    assert_eq!(c.stats().swaps, 1);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_refusal_is_told_whole_in_chunks_and_a_fleet_refuses_swaps() {
    let d = scratch("refuse");
    std::fs::write(d.join("next.onnx"), b"model").unwrap();
    let mut c = component(Some(d.clone()), 1);
    set_next(&mut c, "next.onnx");
    swap(&mut c, [0.0; 3], AUTOPILOT_COMPID);
    drain(&mut c);
    let long = "next.onnx: not for this vehicle: policy trained for crazyflie (airframe 4900), vehicle 1 is px4_quad";
    c.swap_refused(
        MavResult::MAV_RESULT_FAILED,
        &SwapRefusal {
            stage: Stage::Airframe,
            reason: long.into(),
        },
    );
    let out = drain(&mut c);
    assert_eq!(
        acks(&out),
        [(MavResult::MAV_RESULT_FAILED, 0, Stage::Airframe as i32)]
    );
    let t = texts(&out);
    assert_eq!(t.len(), 1, "{t:?}");
    assert!(
        t[0].ends_with(long) && t[0].contains("uav.onnx keeps flying"),
        "{t:?}"
    );
    assert!(
        out.iter()
            .filter(|m| matches!(m, MavMessage::STATUSTEXT(_)))
            .count()
            > 1
    );
    assert_eq!(c.policy_name(), "uav.onnx");
    let mut fleet = component(Some(d.clone()), 4);
    set_next(&mut fleet, "next.onnx");
    swap(&mut fleet, [0.0; 3], AUTOPILOT_COMPID);
    let out = drain(&mut fleet);
    assert_eq!(acks(&out)[0].0, MavResult::MAV_RESULT_DENIED);
    assert!(texts(&out)[0].contains("4 vehicles"), "{:?}", texts(&out));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn autopilot_version_says_ftp_when_the_policies_directory_is_served() {
    let d = scratch("version");
    for (dir, ftp) in [(None, false), (Some(d.clone()), true)] {
        let mut c = component(dir, 1);
        c.handle_message(
            0,
            &GCS,
            &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: 148.0,
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: 1,
                target_component: AUTOPILOT_COMPID,
                ..Default::default()
            }),
        );
        let out = drain(&mut c);
        assert_eq!(acks(&out), [(MavResult::MAV_RESULT_ACCEPTED, 0, 0)]);
        let caps = out.iter().find_map(|m| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.capabilities),
            _ => None,
        });
        assert_eq!(
            caps.unwrap()
                .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_FTP),
            ftp
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn ftp_lists_the_policies_directory_and_answers_the_asker() {
    let d = scratch("ftp");
    std::fs::write(d.join("uav.onnx"), b"12345").unwrap();
    let mut c = component(Some(d.clone()), 1);
    let h = mavftp::Header {
        seq: 4,
        opcode: mavftp::op::LIST_DIRECTORY,
        ..Default::default()
    };
    let ftp = |comp| {
        MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: 1,
            target_component: comp,
            payload: mavftp::Payload::new(h, b"/").to_bytes(),
        })
    };
    // The flight controller's FTP request: not ours.
    c.handle_message(0, &GCS, &ftp(1));
    assert!(drain(&mut c).is_empty());
    c.handle_message(0, &GCS, &ftp(AUTOPILOT_COMPID));
    let out = drain(&mut c);
    let MavMessage::FILE_TRANSFER_PROTOCOL(r) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!((r.target_system, r.target_component), (255, 190));
    let p = mavftp::Payload::parse(&r.payload);
    assert_eq!(p.header.seq, 5);
    assert_eq!(p.data(), b"Fuav.onnx\t5\0");
    let _ = std::fs::remove_dir_all(&d);
}

mod hostile {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever a ground station sends (any command and floats, any bytes as a string
        /// parameter's name or value): no panic, and a command addressed to us is answered by
        /// exactly one final or IN_PROGRESS COMMAND_ACK.
        #[test]
        fn any_command_or_string_parameter_is_answered_never_a_panic(
            command in prop_oneof![
                Just(SWAP_COMMAND),
                Just(MavCmd::MAV_CMD_REQUEST_MESSAGE),
                Just(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
                Just(MavCmd::MAV_CMD_USER_2),
            ],
            p in proptest::array::uniform7(prop_oneof![
                Just(f32::NAN), Just(f32::INFINITY), Just(-0.0f32), Just(1.0f32),
                Just(65535.0f32), -1e9f32..1e9f32,
            ]),
            id in proptest::collection::vec(any::<u8>(), 16),
            value in proptest::collection::vec(any::<u8>(), 128),
        ) {
            let d = scratch("hostile");
            std::fs::write(d.join("a.onnx"), b"x").unwrap();
            let mut c = component(Some(d.clone()), 1);
            let mut idb = [0u8; 16];
            idb.copy_from_slice(&id);
            let mut vb = [0u8; 128];
            vb.copy_from_slice(&value);
            c.handle_message(0, &GCS, &MavMessage::PARAM_EXT_SET(PARAM_EXT_SET_DATA {
                target_system: 1,
                target_component: AUTOPILOT_COMPID,
                param_id: idb.into(),
                param_value: vb.into(),
                param_type: MavParamExtType::MAV_PARAM_EXT_TYPE_CUSTOM,
            }));
            set_next(&mut c, "a.onnx");
            c.handle_message(0, &GCS, &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0], param2: p[1], param3: p[2], param4: p[3],
                param5: p[4], param6: p[5], param7: p[6],
                command,
                target_system: 1,
                target_component: AUTOPILOT_COMPID,
                confirmation: 0,
            }));
            let out = drain(&mut c);
            prop_assert_eq!(acks(&out).len(), 1, "{:?}", out);
            let _ = std::fs::remove_dir_all(&d);
        }
    }
}
