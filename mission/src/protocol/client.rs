//! The ground station's end of the mission protocol: [`MissionClient`].

use super::*;

/// What a finished client operation produced.
#[derive(Debug, Clone, PartialEq)]
pub enum Completed {
    Downloaded {
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Uploaded {
        mission_type: MavMissionType,
    },
    Cleared {
        mission_type: MavMissionType,
    },
    CurrentSet(u16),
}

/// Why a client operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientError {
    #[error("no answer from the vehicle after {MAX_RETRIES} retries")]
    Timeout,
    #[error("the vehicle refused: {0:?}")]
    Rejected(MavMissionResult),
    #[error("another mission operation is in progress")]
    Busy,
    #[error("a plan has at most 65535 items")]
    TooManyItems,
    #[error("MAV_MISSION_TYPE_ALL can only be cleared")]
    InvalidType,
}

/// What the ground-station side reports.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientEvent {
    /// The operation started last has finished.
    Done(Result<Completed, ClientError>),
    /// The vehicle's `MISSION_CURRENT`.
    Current {
        seq: u16,
        total: u16,
        state: MissionState,
    },
    /// The vehicle's `MISSION_ITEM_REACHED`.
    ItemReached(u16),
}

#[derive(Debug, Clone)]
enum Op {
    Idle,
    ListRequested {
        mission_type: MavMissionType,
    },
    Downloading {
        mission_type: MavMissionType,
        count: u16,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Uploading {
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Clearing {
        mission_type: MavMissionType,
    },
    SettingCurrent {
        seq: u16,
    },
}

/// The ground-station end of the mission protocol, talking to one vehicle.
#[derive(Debug, Clone)]
pub struct MissionClient {
    own: Peer,
    target: Peer,
    op: Op,
    /// What is resent on a timeout.
    last_sent: Option<MavMessage>,
    deadline_ms: u64,
    retries: u32,
    tx: VecDeque<MavMessage>,
    events: VecDeque<ClientEvent>,
}

impl MissionClient {
    /// A ground station `(own_sys, own_comp)` for the vehicle `(target_sys, target_comp)`.
    /// A `target_comp` of 0 accepts answers from any component of the target system.
    pub fn new(own_sys: u8, own_comp: u8, target_sys: u8, target_comp: u8) -> Self {
        Self {
            own: Peer {
                system: own_sys,
                component: own_comp,
            },
            target: Peer {
                system: target_sys,
                component: target_comp,
            },
            op: Op::Idle,
            last_sent: None,
            deadline_ms: 0,
            retries: 0,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn is_busy(&self) -> bool {
        !matches!(self.op, Op::Idle)
    }

    fn begin(&mut self, now_ms: u64, op: Op, msg: MavMessage, timeout_ms: u64) {
        self.op = op;
        self.retries = 0;
        self.send(now_ms, msg, timeout_ms);
    }

    fn send(&mut self, now_ms: u64, msg: MavMessage, timeout_ms: u64) {
        self.last_sent = Some(msg.clone());
        self.deadline_ms = now_ms + timeout_ms;
        self.tx.push_back(msg);
    }

    fn finish(&mut self, result: Result<Completed, ClientError>) {
        self.op = Op::Idle;
        self.last_sent = None;
        self.events.push_back(ClientEvent::Done(result));
    }

    /// Read the vehicle's flight plan (`mission_type` MISSION), fence or rally points.
    pub fn start_download(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        if slot(mission_type).is_none() {
            return Err(ClientError::InvalidType);
        }
        let msg = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        });
        self.begin(now_ms, Op::ListRequested { mission_type }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Write `items` as the vehicle's plan of `mission_type` (seq, target and type fields are
    /// filled in here). An empty list clears the plan (the spec's upload of count 0).
    pub fn start_upload(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
        mut items: Vec<MISSION_ITEM_INT_DATA>,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        if slot(mission_type).is_none() {
            return Err(ClientError::InvalidType);
        }
        if items.len() > u16::MAX as usize {
            return Err(ClientError::TooManyItems);
        }
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16;
            it.target_system = self.target.system;
            it.target_component = self.target.component;
            it.mission_type = mission_type;
            it.current = (i == 0) as u8;
        }
        let msg = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
            opaque_id: 0,
        });
        self.begin(
            now_ms,
            Op::Uploading {
                mission_type,
                items,
            },
            msg,
            TIMEOUT_MS,
        );
        Ok(())
    }

    /// Clear the vehicle's plan of `mission_type` (`ALL` clears all three).
    pub fn start_clear(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        let msg = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        });
        self.begin(now_ms, Op::Clearing { mission_type }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Make item `seq` current (`MISSION_SET_CURRENT`; done when `MISSION_CURRENT` says so).
    pub fn start_set_current(&mut self, now_ms: u64, seq: u16) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        let msg = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq,
            target_system: self.target.system,
            target_component: self.target.component,
        });
        self.begin(now_ms, Op::SettingCurrent { seq }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Give up the operation in progress (an upload is cancelled on the vehicle too, which
    /// keeps its old plan). Emits `Done(Err(Rejected(OPERATION_CANCELLED)))`.
    pub fn cancel(&mut self) {
        let t = match &self.op {
            Op::Idle => return,
            Op::Uploading { mission_type, .. } => Some(*mission_type),
            _ => None,
        };
        if let Some(mission_type) = t {
            self.tx.push_back(self.ack_msg(
                mission_type,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            ));
        }
        self.finish(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
        )));
    }

    fn ack_msg(&self, mission_type: MavMissionType, result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        })
    }

    fn request_msg(&self, mission_type: MavMissionType, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        })
    }

    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<ClientEvent> {
        self.events.pop_front()
    }

    /// When `handle_timeout` must next be called, ms.
    pub fn poll_timeout(&self) -> Option<u64> {
        (!matches!(self.op, Op::Idle)).then_some(self.deadline_ms)
    }

    fn is_from_target(&self, from_sys: u8, from_comp: u8) -> bool {
        from_sys == self.target.system
            && (self.target.component == COMP_ID_ALL || from_comp == self.target.component)
    }

    fn to_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.own.system
            && (target_component == self.own.component || target_component == COMP_ID_ALL)
    }

    /// Feed one received message. True if it was a mission-protocol message from the target
    /// vehicle (to us, or broadcast `MISSION_CURRENT`/`MISSION_ITEM_REACHED`).
    pub fn handle_message(
        &mut self,
        now_ms: u64,
        from_sys: u8,
        from_comp: u8,
        msg: &MavMessage,
    ) -> bool {
        if !self.is_from_target(from_sys, from_comp) {
            return false;
        }
        match msg {
            MavMessage::MISSION_CURRENT(m) => {
                self.events.push_back(ClientEvent::Current {
                    seq: m.seq,
                    total: m.total,
                    state: m.mission_state,
                });
                if let Op::SettingCurrent { seq } = self.op
                    && m.seq == seq
                {
                    self.finish(Ok(Completed::CurrentSet(seq)));
                }
            }
            MavMessage::MISSION_ITEM_REACHED(m) => {
                self.events.push_back(ClientEvent::ItemReached(m.seq));
            }
            MavMessage::MISSION_COUNT(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_count(now_ms, m.mission_type, m.count);
            }
            MavMessage::MISSION_ITEM_INT(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, m.clone());
            }
            MavMessage::MISSION_ITEM(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, item_from_legacy(m));
            }
            MavMessage::MISSION_REQUEST_INT(m)
                if self.to_us(m.target_system, m.target_component) =>
            {
                self.on_request(now_ms, m.mission_type, m.seq, false);
            }
            MavMessage::MISSION_REQUEST(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_request(now_ms, m.mission_type, m.seq, true);
            }
            MavMessage::MISSION_ACK(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_ack(m.mission_type, m.mavtype);
            }
            _ => return false,
        }
        true
    }

    fn on_count(&mut self, now_ms: u64, t: MavMissionType, count: u16) {
        let Op::ListRequested { mission_type } = self.op else {
            return; // a repeated COUNT while downloading, or a stray one
        };
        if t != mission_type {
            return;
        }
        if count == 0 {
            self.tx
                .push_back(self.ack_msg(mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            self.finish(Ok(Completed::Downloaded {
                mission_type,
                items: Vec::new(),
            }));
            return;
        }
        self.op = Op::Downloading {
            mission_type,
            count,
            items: Vec::with_capacity(count as usize),
        };
        self.retries = 0;
        let msg = self.request_msg(mission_type, 0);
        self.send(now_ms, msg, ITEM_TIMEOUT_MS);
    }

    fn on_item(&mut self, now_ms: u64, item: MISSION_ITEM_INT_DATA) {
        let Op::Downloading {
            mission_type,
            count,
            items,
        } = &mut self.op
        else {
            return;
        };
        if item.mission_type != *mission_type || item.seq as usize != items.len() {
            return; // duplicate or out of order: the timer asks again
        }
        let (mission_type, count) = (*mission_type, *count);
        let mut item = item;
        item.target_system = 0;
        item.target_component = 0;
        items.push(item);
        self.retries = 0;
        if items.len() as u16 == count {
            let items = std::mem::take(items);
            self.tx
                .push_back(self.ack_msg(mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            self.finish(Ok(Completed::Downloaded {
                mission_type,
                items,
            }));
        } else {
            let next = items.len() as u16;
            let msg = self.request_msg(mission_type, next);
            self.send(now_ms, msg, ITEM_TIMEOUT_MS);
        }
    }

    fn on_request(&mut self, now_ms: u64, t: MavMissionType, seq: u16, legacy: bool) {
        let Op::Uploading {
            mission_type,
            items,
        } = &self.op
        else {
            return;
        };
        if t != *mission_type {
            return;
        }
        let Some(item) = items.get(seq as usize) else {
            return;
        };
        let msg = if legacy {
            MavMessage::MISSION_ITEM(item_to_legacy(item))
        } else {
            MavMessage::MISSION_ITEM_INT(item.clone())
        };
        self.retries = 0;
        self.send(now_ms, msg, TIMEOUT_MS);
    }

    fn on_ack(&mut self, t: MavMissionType, result: MavMissionResult) {
        let accepted = result == MavMissionResult::MAV_MISSION_ACCEPTED;
        match &self.op {
            Op::Uploading { mission_type, .. } if *mission_type == t => {
                let mission_type = *mission_type;
                self.finish(if accepted {
                    Ok(Completed::Uploaded { mission_type })
                } else {
                    Err(ClientError::Rejected(result))
                });
            }
            Op::Clearing { mission_type } if *mission_type == t => {
                let mission_type = *mission_type;
                self.finish(if accepted {
                    Ok(Completed::Cleared { mission_type })
                } else {
                    Err(ClientError::Rejected(result))
                });
            }
            Op::ListRequested { mission_type } | Op::Downloading { mission_type, .. }
                if *mission_type == t && !accepted =>
            {
                self.finish(Err(ClientError::Rejected(result)));
            }
            _ => {}
        }
    }

    /// Advance timers to `now_ms`: resend the last message (1500 ms, or 250 ms when waiting
    /// for an item), up to 5 times, then fail with [`ClientError::Timeout`].
    pub fn handle_timeout(&mut self, now_ms: u64) {
        if matches!(self.op, Op::Idle) || now_ms < self.deadline_ms {
            return;
        }
        if self.retries >= MAX_RETRIES {
            if let Op::Uploading { mission_type, .. } = self.op {
                // Tell the vehicle to drop the partial upload (it keeps its old plan).
                self.tx.push_back(self.ack_msg(
                    mission_type,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                ));
            }
            self.finish(Err(ClientError::Timeout));
            return;
        }
        self.retries += 1;
        let timeout = if matches!(self.op, Op::Downloading { .. }) {
            ITEM_TIMEOUT_MS
        } else {
            TIMEOUT_MS
        };
        if let Some(msg) = self.last_sent.clone() {
            self.send(now_ms, msg, timeout);
        }
    }
}
