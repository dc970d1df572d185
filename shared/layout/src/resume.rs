//! [`Resume`]: a worker's request, at its start, for the raw samples it
//! needs from its sensor's acquisition.
//!
//! Why: a worker replaced after a crash or a hang resumes its filter state
//! from a checkpoint up to a minute of data old, while acquisition has moved
//! on. Without this request the samples between the checkpoint and the new
//! worker's first one never reach a filter: their rows are lost (a gap) and
//! the resumed state differs from the one that would have seen them, for as
//! long as the offset takes to converge again. Acquisition keeps its last
//! samples and sends them again from the asked-for `seq`, so a replaced
//! worker continues exactly where its checkpoint stopped.

use core::mem::{align_of, offset_of, size_of};

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Bits of [`Resume::flags`].
pub mod resume_flags {
    /// The worker starts without a checkpoint: it asks for the stream from
    /// its first sample (`seq` 0).
    pub const COLD: u32 = 1 << 0;
}

/// A worker's request for raw samples from `seq` on.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("incline::Resume/v1")]
#[repr(C)]
pub struct Resume {
    /// Station-wide body segment number.
    pub segment_id: u32,
    /// [`resume_flags`] bits.
    pub flags: u32,
    /// The first raw `seq` the worker has not filtered.
    pub seq: u64,
    /// Host `CLOCK_MONOTONIC` ns when the worker asked: identifies the
    /// request (a worker asks once), and lets an acquisition that started
    /// later ignore a request older than itself.
    pub request_ns: u64,
    /// The worker's process id, for messages.
    pub worker_pid: u32,
    /// Zero.
    pub reserved: u32,
}

/// Size of [`Resume`] in bytes; part of the `v1` contract.
pub const RESUME_SIZE: usize = 32;

const _: () = assert!(size_of::<Resume>() == RESUME_SIZE);
const _: () = assert!(align_of::<Resume>() == 8);
const _: () = assert!(offset_of!(Resume, seq) == 8);
const _: () = assert!(offset_of!(Resume, request_ns) == 16);
const _: () = assert!(offset_of!(Resume, worker_pid) == 24);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resume_has_a_versioned_type_name() {
        // SAFETY: reading the type name has no preconditions; the trait
        // method is unsafe only for implementors.
        #[allow(unsafe_code)]
        let name = unsafe { <Resume as ZeroCopySend>::type_name() };
        assert_eq!(name, "incline::Resume/v1");
        assert_eq!(Resume::default().seq, 0);
    }
}
