//! Any bytes given to the world-file parser: an error or a world, never a panic; a world that
//! parses writes and reads back identical.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mission::world_file::WorldFile;

fuzz_target!(|data: &[u8]| {
    if let Ok(world) = WorldFile::parse(data, "fuzz.world.json") {
        let text = WorldFile::to_json(&world);
        let again = WorldFile::parse(text.as_bytes(), "fuzz.world.json").expect("reads back");
        assert_eq!(again, world);
    }
});
