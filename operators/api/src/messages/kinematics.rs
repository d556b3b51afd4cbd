//! Messages of the kinematics operators. Kind ids: see `crate::message` for this module's range.

use crate::message::KindInfo;

pub(crate) const KINDS: &[KindInfo] = &[];
