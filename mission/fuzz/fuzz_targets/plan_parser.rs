//! Any bytes given to the plan parser: an error or a plan, never a panic. A plan that parses
//! also gives a mission, writes, and reads back to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mission::plan::Plan;

fuzz_target!(|data: &[u8]| {
    if let Ok(plan) = Plan::parse(data, "fuzz.plan") {
        let mission = plan
            .mission("fuzz.plan")
            .expect("a parsed plan gives a mission");
        let text = plan.to_json();
        let again = Plan::parse(text.as_bytes(), "fuzz.plan").expect("a written plan reads back");
        assert_eq!(again.to_json(), text);
        assert_eq!(
            again.mission("fuzz.plan").map(|m| m.gates.len()),
            Ok(mission.gates.len())
        );
    }
});
