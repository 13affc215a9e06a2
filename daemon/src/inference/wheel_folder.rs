//! A folder of shared libraries provisioned from a pinned wheel: the OpenVINO plugin EP and
//! the OpenVINO runtime both come this way (the only reachable source of either is PyPI).
//!
//! Lookup order: an environment variable, then a config key (an explicit path that does not
//! exist is an error, never a download), then the per-user cache
//! (`<cache>/<folder>/<library>`). On a miss, pip downloads the pinned wheel once per machine,
//! its SHA-256 is checked, the libraries are extracted into a folder of this process's own
//! and moved into the cache with one atomic rename, so concurrent first starts never see a
//! half-written folder.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::inference::runtime_library::{cache_dir, download_wheel, ProvisionError};

/// One pinned wheel and what to take from it.
#[derive(Debug)]
pub struct WheelFolder {
    /// What it is, for messages ("OpenVINO plugin").
    pub label: &'static str,
    /// The pip requirement (`name==version`).
    pub requirement: &'static str,
    /// The wheel's platform tag.
    pub platform: &'static str,
    /// SHA-256 of the wheel file.
    pub sha256: &'static str,
    /// Download size, for the progress line.
    pub size: &'static str,
    /// The cache folder's name (`<name>-<version>`).
    pub folder: &'static str,
    /// The wheel folder the libraries are in (with a trailing `/`).
    pub member_dir: &'static str,
    /// Which files of that folder to extract (the folder's own name; no sub-folders).
    pub keep: fn(&str) -> bool,
    /// The library the caller loads, which must be among them.
    pub library: &'static str,
    /// Environment variable naming the library, overriding config and cache.
    pub env: &'static str,
    /// The config key naming the library.
    pub setting: &'static str,
    /// Serialises provisioning between threads of one process.
    pub lock: &'static Mutex<()>,
}

/// Why the folder's library is not available.
#[derive(Debug, thiserror::Error)]
pub enum FolderError {
    /// An explicit path (the variable or the config key) names no file.
    #[error("{label} not available: {setting} = {}: no such file", path.display())]
    NoFile {
        /// What it is.
        label: &'static str,
        /// The variable or the config key.
        setting: &'static str,
        /// The path it names.
        path: PathBuf,
    },
    /// No wheel exists for this architecture.
    #[error("{label} not available: no {requirement} wheel for {arch}")]
    NoWheel {
        /// What it is.
        label: &'static str,
        /// The pip requirement.
        requirement: &'static str,
        /// This machine's architecture.
        arch: &'static str,
    },
    /// The cache is empty and provisioning it failed.
    #[error(
        "{} not available: cache {} absent and provisioning failed. Fix: let `python3 -m pip` reach PyPI \
         ({}), or set {} to a {}",
        wheel.label, cache.display(), wheel.requirement, wheel.env, wheel.library
    )]
    Provision {
        /// The wheel.
        wheel: &'static WheelFolder,
        /// The cached library's path.
        cache: PathBuf,
        /// The step that failed.
        #[source]
        source: Box<ProvisionError>,
    },
}

impl WheelFolder {
    /// The cached library.
    pub fn cached(&self) -> PathBuf {
        cache_dir().join(self.folder).join(self.library)
    }

    /// Finds the library, provisioning the cache when no path is given and the cache is
    /// empty. `progress` receives a line per download step.
    pub fn locate(&'static self, configured: Option<&Path>, progress: &mut dyn FnMut(&str)) -> Result<PathBuf, FolderError> {
        let explicit = std::env::var_os(self.env)
            .map(|p| (PathBuf::from(p), self.env))
            .or_else(|| configured.map(|p| (p.to_path_buf(), self.setting)));
        if let Some((path, setting)) = explicit {
            return if path.is_file() { Ok(path) } else { Err(FolderError::NoFile { label: self.label, setting, path }) };
        }
        let cached = self.cached();
        if cached.is_file() {
            return Ok(cached);
        }
        if std::env::consts::ARCH != "x86_64" {
            let arch = std::env::consts::ARCH;
            return Err(FolderError::NoWheel { label: self.label, requirement: self.requirement, arch });
        }
        let _guard = self.lock.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if cached.is_file() {
            return Ok(cached);
        }
        match self.provision(&cached, progress) {
            Ok(()) => Ok(cached),
            Err(source) => Err(FolderError::Provision { wheel: self, cache: cached, source: Box::new(source) }),
        }
    }

    fn provision(&self, target: &Path, progress: &mut dyn FnMut(&str)) -> Result<(), ProvisionError> {
        let folder = ProvisionError::parent(target)?;
        let cache = ProvisionError::parent(folder)?;
        fs::create_dir_all(cache).map_err(ProvisionError::io("create", cache))?;
        let download = cache.join(format!("download-{}-{}", self.folder, std::process::id()));
        fs::create_dir_all(&download).map_err(ProvisionError::io("create", &download))?;
        progress(&format!("downloading {} ({}) with pip…", self.requirement, self.size));
        let result = download_wheel(self.requirement, self.platform, self.sha256, &download)
            .and_then(|bytes| self.extract(&bytes, &download.join("libraries")))
            .and_then(|staged| match fs::rename(&staged, folder) {
                Ok(()) => Ok(()),
                // Another process finished first: its folder is as good as ours.
                Err(_) if target.is_file() => Ok(()),
                Err(e) => Err(ProvisionError::io("move the libraries into", folder)(e)),
            });
        let _ = fs::remove_dir_all(&download);
        if result.is_ok() {
            progress(&format!("{} ready at {}", self.label, target.display()));
        }
        result
    }

    /// Writes the kept files of the wheel's library folder into `staged`; returns `staged`.
    fn extract(&self, bytes: &[u8], staged: &Path) -> Result<PathBuf, ProvisionError> {
        fs::create_dir_all(staged).map_err(ProvisionError::io("create", staged))?;
        let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(ProvisionError::Wheel)?;
        for i in 0..archive.len() {
            let mut member = archive.by_index(i).map_err(ProvisionError::Wheel)?;
            let Some(name) = member.name().strip_prefix(self.member_dir).map(str::to_string) else { continue };
            if name.is_empty() || name.contains('/') || !(self.keep)(&name) {
                continue;
            }
            let path = staged.join(&name);
            let mut data = Vec::with_capacity(member.size() as usize);
            member.read_to_end(&mut data).map_err(ProvisionError::io("extract", &path))?;
            fs::write(&path, data).map_err(ProvisionError::io("write", &path))?;
        }
        if !staged.join(self.library).is_file() {
            return Err(ProvisionError::MissingMember { member: format!("{}{}", self.member_dir, self.library) });
        }
        Ok(staged.to_path_buf())
    }
}
