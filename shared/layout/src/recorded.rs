//! [`Recorded`]: the publisher's acknowledgement that a segment's estimates
//! are in its recording (or accounted for as a gap).
//!
//! Why a stream of its own: at full speed a replay must never run further
//! ahead of what is *recorded* than the estimate stream's history can give
//! back to a restarted publisher. Pacing on the worker's estimates (as
//! before) let a replay race on while the publisher was dead, and every row
//! it missed was lost. Acquisition paces on this stream instead, so a dead
//! publisher holds the replay back and a restarted one finds everything it
//! missed in the estimate stream's history.

use core::mem::{align_of, offset_of, size_of};

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Bits of [`Recorded::flags`].
pub mod recorded_flags {
    /// The segment's end-of-stream marker has been seen and everything
    /// before it is recorded.
    pub const END_OF_STREAM: u32 = 1 << 0;
    /// The recording is failing (disk full or I/O error): rows are counted
    /// as unwritten and marked as a gap, not recorded.
    pub const WRITE_FAILING: u32 = 1 << 1;
}

/// How far one segment's recording has got.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("incline::Recorded/v1")]
#[repr(C)]
pub struct Recorded {
    /// Station-wide body segment number.
    pub segment_id: u32,
    /// [`recorded_flags`] bits.
    pub flags: u32,
    /// `seq` of the newest estimate that is written to the recording (or
    /// was accounted for: a duplicate dropped, a row counted as unwritten).
    pub seq: u64,
    /// Device time of that estimate, s.
    pub device_time_s: f64,
    /// Rows in the segment's recording, over every publisher run.
    pub rows_total: u64,
}

/// Size of [`Recorded`] in bytes; part of the `v1` contract.
pub const RECORDED_SIZE: usize = 32;

const _: () = assert!(size_of::<Recorded>() == RECORDED_SIZE);
const _: () = assert!(align_of::<Recorded>() == 8);
const _: () = assert!(offset_of!(Recorded, seq) == 8);
const _: () = assert!(offset_of!(Recorded, device_time_s) == 16);
const _: () = assert!(offset_of!(Recorded, rows_total) == 24);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_has_a_versioned_type_name() {
        // SAFETY: reading the type name has no preconditions; the trait
        // method is unsafe only for implementors.
        #[allow(unsafe_code)]
        let name = unsafe { <Recorded as ZeroCopySend>::type_name() };
        assert_eq!(name, "incline::Recorded/v1");
        assert_eq!(Recorded::default().seq, 0);
    }
}
