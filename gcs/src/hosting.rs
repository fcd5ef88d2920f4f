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

/// This process's CPU time so far, user plus system [s] (from /proc/self/stat; None where
/// that is not readable).
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which is in parentheses and may contain spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat(5), 12 and 13 after the name and state.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let ticks = unsafe { nix::libc::sysconf(nix::libc::_SC_CLK_TCK) };
    (ticks > 0).then(|| (utime + stime) / ticks as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_chunk_the_followers_and_cpu_time_is_read() {
        let f: Vec<(u8, PathBuf)> = (2..=201u8)
            .map(|id| (id, PathBuf::from(format!("v{id}.toml"))))
            .collect();
        let g = host_groups(&f);
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].len(), 2 * HOST_CHUNK);
        assert_eq!(g[0][0..2], ["--host".to_string(), "2=v2.toml".to_string()]);
        let t0 = cpu_seconds().expect("linux");
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        assert!(x != 1);
        assert!(cpu_seconds().unwrap() >= t0);
    }
}
