//! The Go2 wireless remote as it appears in `LowState_.wireless_remote` (40 bytes), an
//! alternative source of velocity commands.
//!
//! Layout (Unitree's `xRockerBtnDataStruct`, little-endian): head (2), buttons (`u16`
//! bit field), lx, rx, ry, L2, ly (`f32` each, sticks in [−1, 1]), 16 idle bytes.

use super::messages::WIRELESS_REMOTE_LEN;

/// A remote button; the value is its bit in the `u16` button field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RemoteButton {
    /// R1 (bit 0).
    R1 = 0,
    /// L1.
    L1 = 1,
    /// Start.
    Start = 2,
    /// Select.
    Select = 3,
    /// R2.
    R2 = 4,
    /// L2.
    L2 = 5,
    /// F1.
    F1 = 6,
    /// F2.
    F2 = 7,
    /// A.
    A = 8,
    /// B.
    B = 9,
    /// X.
    X = 10,
    /// Y.
    Y = 11,
    /// D-pad up.
    Up = 12,
    /// D-pad right.
    Right = 13,
    /// D-pad down.
    Down = 14,
    /// D-pad left (bit 15).
    Left = 15,
}

/// The decoded remote.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WirelessRemote {
    /// Button bits (see [`RemoteButton`]).
    pub buttons: u16,
    /// Left stick, right positive, in [−1, 1].
    pub left_stick_x: f32,
    /// Left stick, forward positive.
    pub left_stick_y: f32,
    /// Right stick, right positive.
    pub right_stick_x: f32,
    /// Right stick, forward positive.
    pub right_stick_y: f32,
    /// Analog L2 trigger.
    pub left_trigger: f32,
}

fn stick(bytes: &[u8; WIRELESS_REMOTE_LEN], offset: usize) -> f32 {
    let value = f32::from_le_bytes([
        bytes[offset],
        bytes[offset + 1],
        bytes[offset + 2],
        bytes[offset + 3],
    ]);
    if value.is_finite() {
        value.clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

impl WirelessRemote {
    /// Decodes the 40 remote bytes; sticks are clamped to [−1, 1], non-finite ones read 0.
    pub fn parse(bytes: &[u8; WIRELESS_REMOTE_LEN]) -> Self {
        Self {
            buttons: u16::from_le_bytes([bytes[2], bytes[3]]),
            left_stick_x: stick(bytes, 4),
            right_stick_x: stick(bytes, 8),
            right_stick_y: stick(bytes, 12),
            left_trigger: stick(bytes, 16),
            left_stick_y: stick(bytes, 20),
        }
    }

    /// Whether `button` is held.
    pub fn is_pressed(&self, button: RemoteButton) -> bool {
        self.buttons & (1 << button as u16) != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_c_layout_by_hand() {
        let mut bytes = [0u8; WIRELESS_REMOTE_LEN];
        bytes[0] = 0x55;
        bytes[1] = 0x51;
        // A (bit 8) and R1 (bit 0): 0x0101 little-endian.
        bytes[2] = 0x01;
        bytes[3] = 0x01;
        bytes[4..8].copy_from_slice(&0.5f32.to_le_bytes()); // lx
        bytes[8..12].copy_from_slice(&(-0.25f32).to_le_bytes()); // rx
        bytes[12..16].copy_from_slice(&f32::NAN.to_le_bytes()); // ry
        bytes[16..20].copy_from_slice(&3.0f32.to_le_bytes()); // L2, clamped
        bytes[20..24].copy_from_slice(&1.0f32.to_le_bytes()); // ly
        let remote = WirelessRemote::parse(&bytes);
        assert!(remote.is_pressed(RemoteButton::A) && remote.is_pressed(RemoteButton::R1));
        assert!(!remote.is_pressed(RemoteButton::B) && !remote.is_pressed(RemoteButton::Left));
        assert_eq!(
            (
                remote.left_stick_x,
                remote.right_stick_x,
                remote.right_stick_y,
                remote.left_trigger,
                remote.left_stick_y
            ),
            (0.5, -0.25, 0.0, 1.0, 1.0)
        );
    }
}
