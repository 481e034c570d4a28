//! Operating-system queries that need `libc` (and so `unsafe`), behind safe functions.

/// Whether a process `pid` exists on this host (`kill(pid, 0)`; one owned by another user exists too).
pub fn process_exists(pid: i32) -> bool {
    if pid <= 0 {
        // 0 and negative pids address process groups, not one process
        return false;
    }
    // SAFETY: kill with signal 0 sends nothing; it only checks that the process exists and may be signalled.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_exists_and_a_reaped_child_does_not() {
        assert!(process_exists(std::process::id() as i32));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id() as i32;
        child.wait().unwrap();
        assert!(!process_exists(pid));
        assert!(!process_exists(0) && !process_exists(-1));
    }
}
