//! The link's side of a hot swap (`crate::swap`): the new model's name and contract take the
//! old one's place, at a tick boundary (the driver calls this between two batches). The link's
//! flight state (home, mission, last action, fault run, the handshake's verdict) goes on: the
//! new policy's first observation carries the old one's last action, as any tick's does. The
//! stack of observations goes on too when the new model stacks as many; otherwise it is made
//! anew for the new model and starts at the next tick.

use super::PolicyLink;
use crate::contract::ModelMetadata;

impl PolicyLink {
    /// The policy `name` of contract `meta` answers the next states.
    pub fn policy_swapped(&mut self, name: &str, meta: ModelMetadata) {
        self.cfg.policy_name = name.to_string();
        if meta.obs_stack != self.cfg.obs_stack {
            self.cfg.obs_stack = meta.obs_stack;
            self.stack = crate::contract::ObsStack::new(meta.obs_stack);
            self.stack_time_usec = None;
        }
        if self.cfg.expect.is_some() {
            self.cfg.expect = Some(meta);
        }
    }
}
