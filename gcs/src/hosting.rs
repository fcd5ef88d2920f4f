//! `gcs up` for large fleets: the followers run in a few `vehicle-sim --host` processes
//! (each hosting up to [`HOST_CHUNK`] vehicles with a socket each, stepped by one 1 kHz
//! loop; vehicle-sim/src/host.rs) instead of one process per vehicle; and the ground
//! station's own CPU time, so its cost per vehicle can be quoted.

use std::path::PathBuf;

/// Scenarios with more followers than this run them in hosting processes under `gcs up`
/// (smaller ones keep one `vehicle-sim` process per vehicle).
pub const HOSTED_ABOVE: usize = 10;
/// Most followers per hosting process.
pub const HOST_CHUNK: usize = 128;

/// The `--host SYSID=FILE` arguments of each hosting process for `followers`.
pub fn host_groups(followers: &[(u8, PathBuf)]) -> Vec<Vec<String>> {
    followers
        .chunks(HOST_CHUNK)
        .map(|group| {
            group
                .iter()
                .flat_map(|(id, file)| ["--host".to_string(), format!("{id}={}", file.display())])
                .collect()
        })
        .collect()
}

/// This process's CPU time so far, user plus system [s] (getrusage; None where it fails).
pub fn cpu_seconds() -> Option<f64> {
    use nix::sys::resource::{getrusage, UsageWho};
    let u = getrusage(UsageWho::RUSAGE_SELF).ok()?;
    let secs = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    Some(secs(u.user_time()) + secs(u.system_time()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_chunk_the_followers_and_cpu_time_grows_with_work() {
        let f: Vec<(u8, PathBuf)> = (2..=201u8)
            .map(|id| (id, PathBuf::from(format!("v{id}.toml"))))
            .collect();
        let g = host_groups(&f);
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].len(), 2 * HOST_CHUNK);
        assert_eq!(g[0][0..2], ["--host".to_string(), "2=v2.toml".to_string()]);
        // Work until this process has used 50 ms more CPU: a reader that does not move (or
        // cannot read) fails by the deadline.
        let (t0, wall) = (cpu_seconds().expect("getrusage"), std::time::Instant::now());
        let mut x = 0u64;
        while cpu_seconds().expect("getrusage") - t0 < 0.05 {
            for i in 0..1_000_000u64 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
            }
            assert!(
                wall.elapsed() < std::time::Duration::from_secs(30),
                "CPU time stayed at {t0} s for 30 s of work"
            );
        }
    }
}
