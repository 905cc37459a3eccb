//! The iceoryx2 root directory of a deployment: created and locked down before any port exists.
//!
//! iceoryx2 0.10 creates its shared memory and sockets owner-only (compiled in), so only
//! processes of the daemon's user can talk to it at all. The root directory adds the rest: no
//! other account may create, replace or delete service files in it.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::Path;

use super::IoError;

/// Creates `root` if missing, sets `mode` on it and refuses a root that another user owns or
/// that is not a directory. `mode` is checked by the config (no group/other write).
pub fn prepare_root(root: &Path, mode: u32) -> Result<(), IoError> {
    let named = |what: &str| IoError(format!("ipc.root {}: {what}", root.display()));
    std::fs::create_dir_all(root).map_err(|e| named(&format!("cannot create: {e}")))?;
    let meta = std::fs::symlink_metadata(root).map_err(|e| named(&e.to_string()))?;
    if !meta.is_dir() {
        return Err(named("is not a directory (a symlink is refused too)"));
    }
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    if meta.uid() != uid {
        return Err(named(&format!(
            "is owned by uid {}, not by this daemon's uid {uid}",
            meta.uid()
        )));
    }
    std::fs::set_permissions(root, std::fs::Permissions::from_mode(mode))
        .map_err(|e| named(&format!("cannot set mode {mode:o}: {e}")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_root_is_created_with_the_configured_mode() {
        let root = std::env::temp_dir().join(format!("weaverd-root-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        prepare_root(&root, 0o750).unwrap();
        let mode = std::fs::metadata(&root).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o750);
        // An existing, too-open root is tightened.
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        prepare_root(&root, 0o700).unwrap();
        let mode = std::fs::metadata(&root).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_file_in_place_of_the_root_is_refused() {
        let root = std::env::temp_dir().join(format!("weaverd-root-file-{}", std::process::id()));
        std::fs::write(&root, b"x").unwrap();
        let err = prepare_root(&root, 0o700).unwrap_err();
        assert!(err.0.contains("ipc.root"), "{err}");
        std::fs::remove_file(&root).unwrap();
    }
}
