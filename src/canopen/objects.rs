//! The object dictionary indices fracaxis uses, CiA 301 and CiA 402, in one table: the host's
//! drive driver, the virtual rotor's dictionary and the CiA 402 helpers all name objects from
//! here. Indices only; what an object holds and how it is scaled is said where it is used.

/// 0x1000 device type: the low 16 bits name the device profile (402 for a drive).
pub const DEVICE_TYPE: u16 = 0x1000;
/// 0x1001 error register.
pub const ERROR_REGISTER: u16 = 0x1001;
/// 0x1005 COB-ID SYNC.
pub const COB_ID_SYNC: u16 = 0x1005;
/// 0x1006 communication cycle period, µs (the SYNC interval).
pub const COMMUNICATION_CYCLE_PERIOD: u16 = 0x1006;
/// 0x1014 COB-ID EMCY.
pub const COB_ID_EMCY: u16 = 0x1014;
/// 0x1016 consumer heartbeat time (sub 1…: node << 16 | ms).
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
/// 0x1017 producer heartbeat time, ms.
pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
/// 0x1018 identity: 1 vendor ID, 2 product code, 3 revision, 4 serial number.
pub const IDENTITY: u16 = 0x1018;
/// 0x603F error code (CiA 402: the last error, 0 = none).
pub const ERROR_CODE: u16 = 0x603F;
/// 0x6040 controlword.
pub const CONTROLWORD: u16 = 0x6040;
/// 0x6041 statusword.
pub const STATUSWORD: u16 = 0x6041;
/// 0x6060 modes of operation.
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// 0x6061 modes of operation display.
pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
/// 0x607C home offset (INTEGER32, position units): the offset between the home position and the
/// zero, applied when homing completes. Drives differ in its sign; the virtual rotor, like KEB's
/// F6, sets 0x6064 = 0x607C at the home position.
pub const HOME_OFFSET: u16 = 0x607C;
/// 0x6098 homing method (INTEGER8): 35 and 37 home on the current position.
pub const HOMING_METHOD: u16 = 0x6098;
/// 0x6064 position actual value, increments.
pub const POSITION_ACTUAL: u16 = 0x6064;
/// 0x606C velocity actual value.
pub const VELOCITY_ACTUAL: u16 = 0x606C;
/// 0x6071 target torque, per mille of the rated torque.
pub const TARGET_TORQUE: u16 = 0x6071;
/// 0x6072 max torque, per mille of the rated torque.
pub const MAX_TORQUE: u16 = 0x6072;
/// 0x6076 motor rated torque, mN·m.
pub const RATED_TORQUE: u16 = 0x6076;
/// 0x6077 torque actual value, per mille of the rated torque.
pub const TORQUE_ACTUAL: u16 = 0x6077;
/// 0x608F position encoder resolution: sub 1 encoder increments, sub 2 motor revolutions.
pub const POSITION_ENCODER_RESOLUTION: u16 = 0x608F;
/// 0x607E polarity: bit 7 position, bit 6 velocity.
pub const POLARITY: u16 = 0x607E;
/// 0x6091 gear ratio: sub 1 motor revolutions, sub 2 driving-shaft revolutions.
pub const GEAR_RATIO: u16 = 0x6091;
/// 0x6092 feed constant: sub 1 feed, sub 2 driving-shaft revolutions.
pub const FEED_CONSTANT: u16 = 0x6092;
/// 0x60A8 SI unit position.
pub const SI_UNIT_POSITION: u16 = 0x60A8;
/// 0x60A9 SI unit velocity.
pub const SI_UNIT_VELOCITY: u16 = 0x60A9;
/// 0x60C2 interpolation time period: sub 1 value (u8), sub 2 index (i8), value·10^index s.
pub const INTERPOLATION_TIME_PERIOD: u16 = 0x60C2;
/// 0x6502 supported drive modes.
pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
