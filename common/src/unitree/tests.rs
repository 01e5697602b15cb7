//! Golden-byte, round-trip, malformed-input, CRC and `.msg`-schema tests of the Go2 codec.

use super::codec::{FieldVisitor, Primitive, UnitreeMessage};
use super::crc::{
    crc32_msb_first_update, pack_low_cmd_c_struct, pack_low_state_c_struct, unitree_crc32,
    LOW_CMD_C_SIZE, LOW_STATE_C_SIZE,
};
use super::*;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Fills every field from a seeded generator (floats finite, so `==` compares).
struct RandomFill(ChaCha8Rng);

impl FieldVisitor for RandomFill {
    fn primitive<P: Primitive>(&mut self, _: &'static str, value: &mut P) {
        *value = P::from_bits_truncating(self.0.random());
    }
    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        values.iter_mut().for_each(|v| self.primitive(name, v));
    }
    fn message<M: UnitreeMessage>(&mut self, _: &'static str, value: &mut M) {
        value.visit_fields(self);
    }
    fn message_array<M: UnitreeMessage>(&mut self, _: &'static str, values: &mut [M]) {
        values.iter_mut().for_each(|v| v.visit_fields(self));
    }
}

fn random_message<M: UnitreeMessage>(seed: u64) -> M {
    let mut message = M::default();
    message.visit_fields(&mut RandomFill(ChaCha8Rng::seed_from_u64(seed)));
    message
}

// ---------------------------------------------------------------- golden bytes

#[test]
fn motor_cmd_golden_bytes() {
    let command = MotorCmd {
        mode: 0x01,
        q: 1.0,
        dq: -2.0,
        tau: 0.5,
        kp: 20.0,
        kd: 0.5,
        reserve: [0x0403_0201, 0, 0xFFFF_FFFF],
    };
    #[rustfmt::skip]
    let expected: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00,             // CDR_LE encapsulation header
        0x01, 0x00, 0x00, 0x00,             // 0: mode (u8), 1–3: padding so q sits at 4
        0x00, 0x00, 0x80, 0x3F,             // 4: q = 1.0 (0x3F800000)
        0x00, 0x00, 0x00, 0xC0,             // 8: dq = −2.0 (0xC0000000)
        0x00, 0x00, 0x00, 0x3F,             // 12: tau = 0.5 (0x3F000000)
        0x00, 0x00, 0xA0, 0x41,             // 16: kp = 20.0 (0x41A00000)
        0x00, 0x00, 0x00, 0x3F,             // 20: kd = 0.5
        0x01, 0x02, 0x03, 0x04,             // 24: reserve[0] little-endian
        0x00, 0x00, 0x00, 0x00,             // 28: reserve[1]
        0xFF, 0xFF, 0xFF, 0xFF,             // 32: reserve[2]; 36 bytes in all
    ];
    assert_eq!(encode_cdr(&command), expected);
    assert_eq!(decode_cdr::<MotorCmd>(&expected), Ok(command));
}

#[test]
fn bms_state_golden_bytes() {
    let bms = BmsState {
        version_high: 1,
        version_low: 2,
        status: 3,
        soc: 99,
        current: -2,
        cycle: 0x0102,
        bq_ntc: [25, 26],
        mcu_ntc: [27, 28],
        cell_vol: std::array::from_fn(|i| 4000 + i as u16),
    };
    #[rustfmt::skip]
    let mut expected: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00,   // header
        1, 2, 3, 99,              // 0–3: version_high, version_low, status, soc
        0xFE, 0xFF, 0xFF, 0xFF,   // 4: current = −2 (i32, already 4-aligned)
        0x02, 0x01,               // 8: cycle = 0x0102 (u16)
        25, 26,                   // 10: bq_ntc[2]
        27, 28,                   // 12: mcu_ntc[2]
    ];
    // 14: cell_vol[15] (u16, 14 is 2-aligned): 4000 + i little-endian; ends at 44.
    for i in 0..15u16 {
        expected.extend_from_slice(&(4000 + i).to_le_bytes());
    }
    assert_eq!(expected.len(), 4 + 44);
    assert_eq!(encode_cdr(&bms), expected);
    assert_eq!(decode_cdr::<BmsState>(&expected), Ok(bms));
}

/// Reads a little-endian f32 / u32 / u8 at `offset` after the header.
fn f32_at(payload: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(payload[4 + offset..8 + offset].try_into().expect("4 bytes"))
}
fn u32_at(payload: &[u8], offset: usize) -> u32 {
    u32::from_le_bytes(payload[4 + offset..8 + offset].try_into().expect("4 bytes"))
}

#[test]
fn low_cmd_cdr_offsets_by_hand() {
    // CDR offsets (after the header): head 0, level_flag 2, frame_reserve 3, sn 4, version
    // 12, bandwidth 20–21; motor_cmd[0].mode at 22, its q aligned up to 24 (… reserve ends
    // 56); motor_cmd[i≥1] starts at 56 + 36(i−1), q at +4; motor_cmd[19] ends at 740;
    // bms_cmd 740–743; wireless_remote 744; led 784; fan 796; gpio 798; reserve aligned to
    // 800; crc 804; 808 bytes, 812 with the header.
    let mut command = LowCmd::go2_initial();
    command.bandwidth = 0xBEEF;
    command.motor_cmd[0].mode = 0x0A;
    command.motor_cmd[0].q = 1.5;
    command.motor_cmd[1].mode = 0x0B;
    command.motor_cmd[1].kd = 0.75;
    command.motor_cmd[19].reserve[2] = 0xDEAD_BEEF;
    command.bms_cmd.off = 0x5A;
    command.wireless_remote[0] = 0x77;
    command.led[11] = 0x66;
    command.gpio = 0x33;
    command.reserve = 0x1234_5678;
    command.update_crc();
    let payload = command.to_cdr();
    assert_eq!(payload.len(), 812);
    assert_eq!(&payload[..4], &[0x00, 0x01, 0x00, 0x00]);
    assert_eq!(&payload[4..8], &[0xFE, 0xEF, 0xFF, 0x00]);
    assert_eq!(&payload[4 + 20..4 + 22], &[0xEF, 0xBE]);
    assert_eq!(payload[4 + 22], 0x0A);
    assert_eq!(&payload[4 + 23..4 + 24], &[0x00], "padding before q");
    assert_eq!(f32_at(&payload, 24), 1.5);
    assert_eq!(payload[4 + 56], 0x0B);
    assert_eq!(f32_at(&payload, 56 + 4 + 16), 0.75); // kd at +20
    assert_eq!(u32_at(&payload, 736), 0xDEAD_BEEF); // motor 19 starts at 704, reserve[2] at +32
    assert_eq!(payload[4 + 740], 0x5A);
    assert_eq!(payload[4 + 744], 0x77);
    assert_eq!(payload[4 + 795], 0x66);
    assert_eq!(payload[4 + 798], 0x33);
    assert_eq!(u32_at(&payload, 800), 0x1234_5678);
    assert_eq!(u32_at(&payload, 804), command.crc);
    assert_eq!(LowCmd::from_cdr(&payload), Ok(command));
}

#[test]
fn low_state_cdr_offsets_by_hand() {
    // CDR offsets: bandwidth 20–21; imu_state.quaternion aligned to 24, gyroscope 40,
    // accelerometer 52, rpy 64, temperature 76; motor_state[0].mode 77, its q aligned to
    // 80, temperature 108, lost 112, reserve 116–123; motor_state[i≥1] at 124 + 48(i−1);
    // [19] ends at 1036; bms_state 1036 (current 1040, cycle 1044, cell_vol 1050–1079);
    // foot_force 1080; foot_force_est 1088; tick 1096; wireless_remote 1100; bit_flag
    // 1140; adc_reel 1144; ntc1 1148; ntc2 1149; power_v 1152; power_a 1156;
    // fan_frequency 1160; reserve 1168; crc 1172; 1176 bytes, 1180 with the header.
    let mut state = LowState::default();
    state.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0];
    state.imu_state.gyroscope[2] = -0.5;
    state.imu_state.temperature = 41;
    state.motor_state[0].mode = 1;
    state.motor_state[0].q = 0.8;
    state.motor_state[0].lost = 7;
    state.motor_state[1].q = -1.5;
    state.motor_state[11].dq = 2.0;
    state.bms_state.current = -3000;
    state.tick = 123_456;
    state.wireless_remote[39] = 0x99;
    state.temperature_ntc2 = 200;
    state.power_v = 28.5;
    state.crc = 0xCAFE_F00D;
    let payload = state.to_cdr();
    assert_eq!(payload.len(), 1180);
    assert_eq!(f32_at(&payload, 24), 1.0);
    assert_eq!(f32_at(&payload, 48), -0.5);
    assert_eq!(payload[4 + 76], 41);
    assert_eq!(payload[4 + 77], 1);
    assert_eq!(f32_at(&payload, 80), 0.8);
    assert_eq!(u32_at(&payload, 112), 7);
    assert_eq!(f32_at(&payload, 124 + 4), -1.5);
    assert_eq!(f32_at(&payload, 124 + 10 * 48 + 8), 2.0); // motor 11 starts at 604, dq at +8
    assert_eq!(u32_at(&payload, 1040) as i32, -3000);
    assert_eq!(u32_at(&payload, 1096), 123_456);
    assert_eq!(payload[4 + 1139], 0x99);
    assert_eq!(payload[4 + 1149], 200);
    assert_eq!(f32_at(&payload, 1152), 28.5);
    assert_eq!(u32_at(&payload, 1172), 0xCAFE_F00D);
    assert_eq!(LowState::from_cdr(&payload), Ok(state));
}

#[test]
fn big_endian_payloads_decode() {
    #[rustfmt::skip]
    let payload = [
        0x00, 0x00, 0x00, 0x00,  // CDR_BE
        0x01, 0x00, 0x00, 0x00,  // mode, padding
        0x3F, 0x80, 0x00, 0x00,  // q = 1.0 big-endian
        0xC0, 0x00, 0x00, 0x00,  // dq = −2.0
        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,  // tau, kp, kd
        0x00, 0x00, 0x00, 0x05, 0, 0, 0, 0, 0, 0, 0, 0,  // reserve = [5, 0, 0]
    ];
    let command = decode_cdr::<MotorCmd>(&payload).expect("big-endian");
    assert_eq!(
        (command.mode, command.q, command.dq, command.reserve),
        (1, 1.0, -2.0, [5, 0, 0])
    );
}

// ---------------------------------------------------------------- malformed input

#[test]
fn every_truncated_payload_is_an_error() {
    let state = random_message::<LowState>(1).to_cdr();
    for len in 0..state.len() {
        assert!(
            LowState::from_cdr(&state[..len]).is_err(),
            "LowState prefix of {len} bytes decoded"
        );
    }
    let command = random_message::<LowCmd>(2).to_cdr();
    for len in 0..command.len() {
        assert!(
            LowCmd::from_cdr(&command[..len]).is_err(),
            "LowCmd prefix of {len} bytes decoded"
        );
    }
    assert_eq!(
        LowState::from_cdr(&state[..3]),
        Err(CdrError::MissingHeader { len: 3 })
    );
    assert!(matches!(
        LowState::from_cdr(&state[..100]),
        Err(CdrError::Truncated { available: 96, .. })
    ));
}

#[test]
fn foreign_headers_and_trailing_bytes_are_errors() {
    let mut payload = LowCmd::go2_initial().to_cdr();
    for identifier in [[0x00, 0x07], [0x00, 0x0B], [0x01, 0x01]] {
        let mut foreign = payload.clone();
        foreign[..2].copy_from_slice(&identifier);
        assert_eq!(
            LowCmd::from_cdr(&foreign),
            Err(CdrError::UnsupportedEncapsulation { found: identifier })
        );
    }
    payload.extend_from_slice(&[0; 3]);
    assert!(
        LowCmd::from_cdr(&payload).is_ok(),
        "final padding is allowed"
    );
    payload.push(0);
    assert_eq!(
        LowCmd::from_cdr(&payload),
        Err(CdrError::TrailingBytes { extra: 4 })
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn messages_round_trip(seed in any::<u64>()) {
        let state: LowState = random_message(seed);
        let bytes = state.to_cdr();
        prop_assert_eq!(LowState::from_cdr(&bytes), Ok(state));
        let command: LowCmd = random_message(seed ^ 0x5555);
        let bytes = command.to_cdr();
        let decoded = LowCmd::from_cdr(&bytes);
        prop_assert_eq!(decoded.clone(), Ok(command));
        prop_assert_eq!(decoded.map(|c| c.to_cdr()), Ok(bytes));
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1300)) {
        let _ = LowState::from_cdr(&bytes);
        let _ = LowCmd::from_cdr(&bytes);
        let mut framed = vec![0x00, 0x01, 0x00, 0x00];
        framed.extend_from_slice(&bytes);
        let state = LowState::from_cdr(&framed);
        prop_assert_eq!(state.is_ok(), (1176..=1179).contains(&bytes.len()));
    }
}

// ---------------------------------------------------------------- CRC

/// Unitree's `crc32_core` exactly as in their SDK: bit by bit over 32-bit words.
fn reference_crc32_core(words: &[u32]) -> u32 {
    let mut crc: u32 = 0xFFFF_FFFF;
    let polynomial: u32 = 0x04C1_1DB7;
    for &data in words {
        let mut bit = 1u32 << 31;
        for _ in 0..32 {
            if crc & 0x8000_0000 != 0 {
                crc = (crc << 1) ^ polynomial;
            } else {
                crc <<= 1;
            }
            if data & bit != 0 {
                crc ^= polynomial;
            }
            bit >>= 1;
        }
    }
    crc
}

fn words(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks_exact(4)
        .map(|w| u32::from_le_bytes(w.try_into().expect("word")))
        .collect()
}

#[test]
fn crc_matches_the_catalogue_and_the_sdk_algorithm() {
    // CRC-32/MPEG-2 catalogue check value.
    assert_eq!(
        crc32_msb_first_update(0xFFFF_FFFF, b"123456789"),
        0x0376_E6E7
    );
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for len_words in [1usize, 2, 3, 17, 203] {
        let bytes: Vec<u8> = (0..4 * len_words).map(|_| rng.random()).collect();
        let all = words(&bytes);
        assert_eq!(
            unitree_crc32(&bytes),
            reference_crc32_core(&all[..len_words - 1]),
            "{len_words} words"
        );
    }
}

#[test]
fn low_cmd_crc_matches_values_computed_in_python() {
    // Computed with Python: struct.pack('<4B4IH2x' + 'B3x5f3I' * 20 + '4B' + '55Bx2I', …)
    // (the packing of unitree_sdk2_python's crc.py), then the SDK's crc32_core over the
    // first 202 little-endian words.
    let initial = LowCmd::go2_initial();
    assert_eq!(initial.crc, 0x06E5_77CD);
    // Slots 0–11 at the Go2 default pose with kp 20, kd 0.5; 12–19 stopped.
    let default = [
        -0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5,
    ];
    let mut standing = initial;
    for (motor, q) in standing.motor_cmd.iter_mut().zip(default) {
        *motor = MotorCmd {
            mode: 1,
            q,
            dq: 0.0,
            tau: 0.0,
            kp: 20.0,
            kd: 0.5,
            reserve: [0; 3],
        };
    }
    assert_eq!(standing.compute_crc(), 0x2A45_5992);
    assert!(
        standing.verify_crc().is_err(),
        "crc still that of the initial command"
    );
    standing.update_crc();
    assert!(standing.verify_crc().is_ok());
    let packed = pack_low_cmd_c_struct(&standing);
    assert_eq!(reference_crc32_core(&words(&packed)[..202]), 0x2A45_5992);
}

/// Packs a message as a C compiler lays out the struct (natural alignment), from the
/// field description — an independent check of the hand-written packing.
struct CLayout {
    bytes: Vec<u8>,
}

fn c_alignment<M: UnitreeMessage>() -> usize {
    struct Widest(usize);
    impl FieldVisitor for Widest {
        fn primitive<P: Primitive>(&mut self, _: &'static str, _: &mut P) {
            self.0 = self.0.max(P::SIZE);
        }
        fn primitive_array<P: Primitive>(&mut self, _: &'static str, _: &mut [P]) {
            self.0 = self.0.max(P::SIZE);
        }
        fn message<M: UnitreeMessage>(&mut self, _: &'static str, _: &mut M) {
            self.0 = self.0.max(c_alignment::<M>());
        }
        fn message_array<M: UnitreeMessage>(&mut self, _: &'static str, _: &mut [M]) {
            self.0 = self.0.max(c_alignment::<M>());
        }
    }
    let mut widest = Widest(1);
    M::default().visit_fields(&mut widest);
    widest.0
}

impl CLayout {
    fn pad_to(&mut self, alignment: usize) {
        while !self.bytes.len().is_multiple_of(alignment) {
            self.bytes.push(0);
        }
    }
    fn pack<M: UnitreeMessage>(message: &M) -> Vec<u8> {
        let mut layout = CLayout { bytes: Vec::new() };
        layout.message("top", &mut message.clone());
        layout.bytes
    }
}

impl FieldVisitor for CLayout {
    fn primitive<P: Primitive>(&mut self, _: &'static str, value: &mut P) {
        self.pad_to(P::SIZE);
        value.put_le(&mut self.bytes);
    }
    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        values.iter_mut().for_each(|v| self.primitive(name, v));
    }
    fn message<M: UnitreeMessage>(&mut self, _: &'static str, value: &mut M) {
        let alignment = c_alignment::<M>();
        self.pad_to(alignment);
        value.visit_fields(self);
        self.pad_to(alignment);
    }
    fn message_array<M: UnitreeMessage>(&mut self, name: &'static str, values: &mut [M]) {
        values.iter_mut().for_each(|v| self.message(name, v));
    }
}

#[test]
fn hand_written_c_packing_equals_natural_c_layout() {
    for seed in 0..8 {
        let command: LowCmd = random_message(seed);
        let packed = pack_low_cmd_c_struct(&command);
        assert_eq!(packed.len(), LOW_CMD_C_SIZE);
        assert_eq!(packed.to_vec(), CLayout::pack(&command));
        let state: LowState = random_message(seed + 100);
        let packed = pack_low_state_c_struct(&state);
        assert_eq!(packed.len(), LOW_STATE_C_SIZE);
        assert_eq!(packed.to_vec(), CLayout::pack(&state));
        assert_eq!(
            state.compute_crc(),
            reference_crc32_core(&words(&packed)[..294])
        );
    }
}

// ---------------------------------------------------------------- the .msg reference

/// One field as a `.msg` file or the codec describes it: name, type, fixed array length.
#[derive(Debug, Clone, PartialEq, Eq)]
struct FieldSpec {
    name: String,
    type_name: String,
    array_len: Option<usize>,
}

struct SchemaLister(Vec<FieldSpec>);

impl SchemaLister {
    fn push(&mut self, name: &str, type_name: &str, array_len: Option<usize>) {
        self.0.push(FieldSpec {
            name: name.into(),
            type_name: type_name.into(),
            array_len,
        });
    }
}

impl FieldVisitor for SchemaLister {
    fn primitive<P: Primitive>(&mut self, name: &'static str, _: &mut P) {
        self.push(name, P::IDL_TYPE, None);
    }
    fn primitive_array<P: Primitive>(&mut self, name: &'static str, values: &mut [P]) {
        self.push(name, P::IDL_TYPE, Some(values.len()));
    }
    fn message<M: UnitreeMessage>(&mut self, name: &'static str, _: &mut M) {
        self.push(name, M::MSG_NAME, None);
    }
    fn message_array<M: UnitreeMessage>(&mut self, name: &'static str, values: &mut [M]) {
        self.push(name, M::MSG_NAME, Some(values.len()));
    }
}

fn codec_fields<M: UnitreeMessage>() -> Vec<FieldSpec> {
    let mut lister = SchemaLister(Vec::new());
    M::default().visit_fields(&mut lister);
    lister.0
}

/// Parses the field lines of a ROS 2 `.msg` file (`type[N] name`, `#` comments; constants
/// `type NAME=value` are skipped).
fn parse_msg(text: &str) -> Vec<FieldSpec> {
    text.lines()
        .map(|line| line.split('#').next().unwrap_or("").trim())
        .filter(|line| !line.is_empty() && !line.contains('='))
        .map(|line| {
            let mut parts = line.split_whitespace();
            let type_part = parts.next().expect("type");
            let name = parts.next().expect("field name").to_owned();
            let (type_name, array_len) = match type_part.split_once('[') {
                Some((base, rest)) => {
                    let len = rest
                        .trim_end_matches(']')
                        .parse()
                        .expect("fixed array length");
                    (base.to_owned(), Some(len))
                }
                None => (type_part.to_owned(), None),
            };
            FieldSpec {
                name,
                type_name,
                array_len,
            }
        })
        .collect()
}

/// Fields that are `int8` in the ROS `.msg` but `uint8` in Unitree's SDK and on the robot
/// (see the reference's SOURCES.txt).
const UINT8_ON_THE_ROBOT: [(&str, &str); 6] = [
    ("LowState", "temperature_ntc1"),
    ("LowState", "temperature_ntc2"),
    ("MotorState", "temperature"),
    ("IMUState", "temperature"),
    ("BmsState", "bq_ntc"),
    ("BmsState", "mcu_ntc"),
];

fn check_against_msg<M: UnitreeMessage>(folder: &std::path::Path) {
    let path = folder.join(format!("{}.msg", M::MSG_NAME));
    let text = std::fs::read_to_string(&path).expect("read .msg");
    let mut expected = parse_msg(&text);
    for field in &mut expected {
        if UINT8_ON_THE_ROBOT.contains(&(M::MSG_NAME, field.name.as_str())) {
            assert_eq!(
                field.type_name,
                "int8",
                "{}.{} changed in the reference",
                M::MSG_NAME,
                field.name
            );
            field.type_name = "uint8".into();
        }
    }
    assert_eq!(
        codec_fields::<M>(),
        expected,
        "{} differs from {}",
        M::MSG_NAME,
        path.display()
    );
}

#[test]
fn codec_fields_equal_the_reference_msg_files() {
    let folder = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/reference/unitree_idl/unitree_ros2_msg/unitree_go"
    ));
    if !folder.is_dir() {
        println!("skipped: reference folder absent");
        return;
    }
    check_against_msg::<LowState>(folder);
    check_against_msg::<LowCmd>(folder);
    check_against_msg::<MotorState>(folder);
    check_against_msg::<MotorCmd>(folder);
    check_against_msg::<ImuState>(folder);
    check_against_msg::<BmsState>(folder);
    check_against_msg::<BmsCmd>(folder);
}

#[test]
fn the_ros2msg_schema_lists_the_codec_fields_and_each_nested_type_once() {
    let separator = format!("{}\n", "=".repeat(80));
    let with_package = |fields: Vec<FieldSpec>| -> Vec<FieldSpec> {
        fields
            .into_iter()
            .map(|mut f| {
                if !f.type_name.starts_with("int")
                    && !f.type_name.starts_with("uint")
                    && !f.type_name.starts_with("float")
                {
                    f.type_name = format!("unitree_go/{}", f.type_name);
                }
                f
            })
            .collect()
    };
    let text = crate::unitree::ros2msg_definition::<LowState>();
    let sections: Vec<&str> = text.split(separator.as_str()).collect();
    assert_eq!(
        parse_msg(sections[0]),
        with_package(codec_fields::<LowState>())
    );
    let mut names: Vec<&str> = Vec::new();
    for section in &sections[1..] {
        let (header, body) = section.split_once('\n').expect("MSG line");
        let name = header
            .strip_prefix("MSG: unitree_go/")
            .expect("MSG: header");
        names.push(name);
        let expected = match name {
            "IMUState" => codec_fields::<ImuState>(),
            "MotorState" => codec_fields::<MotorState>(),
            "BmsState" => codec_fields::<BmsState>(),
            other => panic!("unexpected nested type {other}"),
        };
        assert_eq!(parse_msg(body), with_package(expected), "{name}");
    }
    names.sort_unstable();
    assert_eq!(names, ["BmsState", "IMUState", "MotorState"]);
    let command = crate::unitree::ros2msg_definition::<LowCmd>();
    assert!(
        command.contains("unitree_go/MotorCmd[20] motor_cmd\n"),
        "{command}"
    );
    assert_eq!(command.matches("MSG: unitree_go/MotorCmd\n").count(), 1);
}
