//! `[drive]` commissioning keys (issue 10): `write_cycle_period`, `polarity`, `[[drive.sdo]]`,
//! in single-axis files and per `[[axis]]`.

use super::*;
use crate::canopen::commissioning::SdoType;

const BASE: &str = r#"
[controller]
law = "pid"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035
"#;

fn parse(s: &str) -> Result<Config, ConfigError> {
    Config::parse(s, Path::new("test.toml"))
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.trim() == needle)
        .map(|i| i + 1)
        .unwrap_or_else(|| panic!("{needle:?} not in the text"))
}

#[test]
fn defaults_write_the_cycle_period_with_normal_polarity_and_no_extra_writes() {
    let c = parse(BASE).unwrap();
    assert!(c.drive.write_cycle_period);
    assert_eq!(c.drive.polarity, Polarity::Normal);
    assert!(c.drive.sdo.is_empty());
}

#[test]
fn drive_sdo_writes_keep_file_order_and_types() {
    let text = format!(
        "{BASE}\n[drive]\npolarity = \"reversed\"\n\n[[drive.sdo]]\nindex = 0x3501\nsub = 2\ntype = \"i16\"\nvalue = -300\nnote = \"current loop gain\"\n\n[[drive.sdo]]\nindex = 0x6072\nsub = 0\ntype = \"u16\"\nvalue = 1500\n"
    );
    let c = parse(&text).unwrap();
    assert_eq!(c.drive.polarity, Polarity::Reversed);
    let w: Vec<_> = c.drive.sdo.iter().copied().collect();
    assert_eq!(w.len(), 2);
    assert_eq!(
        (w[0].index, w[0].sub, w[0].kind, w[0].value),
        (0x3501, 2, SdoType::I16, -300)
    );
    assert_eq!(w[0].note(), "current loop gain");
    assert_eq!(w[0].line, line_of(&text, "index = 0x3501"));
    assert_eq!(w[0].bytes(), ([0xD4, 0xFE, 0xFF, 0xFF], 2));
    assert_eq!(
        (w[1].index, w[1].kind, w[1].value),
        (0x6072, SdoType::U16, 1500)
    );
    assert_eq!(w[1].note(), "");
}

#[test]
fn a_value_outside_its_type_is_refused_at_its_line() {
    for (ty, value, range) in [
        ("u8", "256", "0 … 255"),
        ("u8", "-1", "0 … 255"),
        ("i8", "128", "-128 … 127"),
        ("u16", "65536", "0 … 65535"),
        ("i16", "-32769", "-32768 … 32767"),
        ("u32", "4294967296", "0 … 4294967295"),
        ("i32", "2147483648", "-2147483648 … 2147483647"),
    ] {
        let text = format!(
            "{BASE}\n[[drive.sdo]]\nindex = 0x2000\nsub = 1\ntype = \"{ty}\"\nvalue = {value}\n"
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(
            e.line,
            Some(line_of(&text, &format!("value = {value}"))),
            "{ty}"
        );
        assert!(
            e.message.contains("2000:01") && e.message.contains(range),
            "{}",
            e.message
        );
    }
    let text =
        format!("{BASE}\n[[drive.sdo]]\nindex = 0x2000\nsub = 1\ntype = \"f32\"\nvalue = 1\n");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.line, Some(line_of(&text, "type = \"f32\"")));
    let text =
        format!("{BASE}\n[[drive.sdo]]\nindex = 0x12000\nsub = 1\ntype = \"u8\"\nvalue = 1\n");
    assert_eq!(
        parse(&text).unwrap_err().line,
        Some(line_of(&text, "index = 0x12000"))
    );
    let text =
        format!("{BASE}\n[[drive.sdo]]\nindex = 0x2000\nsub = 256\ntype = \"u8\"\nvalue = 1\n");
    assert_eq!(
        parse(&text).unwrap_err().line,
        Some(line_of(&text, "sub = 256"))
    );
    let text = format!(
        "{BASE}\n[[drive.sdo]]\nindex = 0x2000\nsub = 1\ntype = \"u8\"\nvalue = 1\nwhy = \"x\"\n"
    );
    assert!(parse(&text).unwrap_err().message.contains("why"));
}

#[test]
fn a_period_that_0x60c2_cannot_hold_is_refused_unless_the_writes_are_off() {
    // 2.56 ms: 256·10⁻⁵ s, no UNSIGNED8 value.
    let text = BASE.replace("period = 0.006", "period = 0.00256");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.line, Some(line_of(&text, "period = 0.00256")));
    assert!(
        e.message.contains("0x60C2") && e.message.contains("write_cycle_period"),
        "{}",
        e.message
    );
    let off = format!("{text}\n[drive]\nwrite_cycle_period = false\n");
    assert!(!parse(&off).unwrap().drive.write_cycle_period);
    let e = parse(&format!("{BASE}\n[drive]\npolarity = \"backwards\"\n")).unwrap_err();
    assert!(e.message.contains("backwards"), "{}", e.message);
}

#[test]
fn an_axis_list_of_drive_sdo_replaces_the_top_level_one() {
    let text = format!(
        "{BASE}\n[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n\n[[drive.sdo]]\nindex = 0x2000\nsub = 1\ntype = \"u8\"\nvalue = 1\n\n[[drive.sdo]]\nindex = 0x2000\nsub = 2\ntype = \"u8\"\nvalue = 2\n\n[[axis]]\nname = \"a\"\nnode_id = 1\n\n[[axis]]\nname = \"b\"\nnode_id = 2\n\n[[axis.drive.sdo]]\nindex = 0x2100\nsub = 0\ntype = \"u32\"\nvalue = 7\n"
    );
    let axes = AxesConfig::parse(&text, Path::new("test.toml")).unwrap();
    let list = |name: &str| -> Vec<(u16, u8, i64)> {
        axes.axis(name)
            .unwrap()
            .config
            .drive
            .sdo
            .iter()
            .map(|w| (w.index, w.sub, w.value))
            .collect()
    };
    assert_eq!(list("a"), [(0x2000, 1, 1), (0x2000, 2, 2)]);
    assert_eq!(list("b"), [(0x2100, 0, 7)]);
    // An error in the axis's own list points at its line.
    let bad = text.replace("value = 7", "value = -7");
    let e = AxesConfig::parse(&bad, Path::new("test.toml")).unwrap_err();
    assert_eq!(e.line, Some(line_of(&bad, "value = -7")));
    assert!(e.message.starts_with("axis \"b\""), "{}", e.message);
}

#[test]
fn feedback_is_on_by_default_and_per_axis() {
    assert!(parse(BASE).unwrap().drive.feedback);
    let off = format!("{BASE}\n[drive]\nfeedback = false\n");
    assert!(!parse(&off).unwrap().drive.feedback);
    let text = format!("{BASE}\n[drive]\nfeedback = \"yes\"\n");
    let e = parse(&text).unwrap_err();
    let at = format!("test.toml:{}", line_of(&text, "feedback = \"yes\""));
    assert!(e.to_string().contains(&at), "{e}");
    assert!(e.to_string().contains("boolean"), "{e}");
    let two = format!(
        "{BASE}\n[[axis]]\nname = \"a\"\nnode_id = 1\n\n[[axis]]\nname = \"b\"\nnode_id = 2\n[axis.drive]\nfeedback = false\n"
    );
    let axes = crate::config::AxesConfig::parse(&two, Path::new("test.toml")).unwrap();
    let got: Vec<bool> = axes.axes.iter().map(|a| a.config.drive.feedback).collect();
    assert_eq!(got, [true, false]);
}

#[test]
fn homing_method_is_35_or_37_and_off_by_default() {
    use crate::config::HomingMethod;
    let c = parse(BASE).unwrap();
    assert_eq!(c.drive.homing_method, None);
    assert_eq!(c.drive.homing_timeout, std::time::Duration::from_secs(2));
    for (code, want) in [
        (35, HomingMethod::CurrentPosition35),
        (37, HomingMethod::CurrentPosition37),
    ] {
        let text = format!("{BASE}\n[drive]\nhoming_method = {code}\nhoming_timeout_ms = 500\n");
        let c = parse(&text).unwrap();
        assert_eq!(c.drive.homing_method, Some(want));
        assert_eq!(i64::from(want.code()), code);
        assert_eq!(
            c.drive.homing_timeout,
            std::time::Duration::from_millis(500)
        );
    }
    // A method that searches a switch or an index moves the axis: refused, with its line.
    for code in [1, 17, 34, 36, 0, -1] {
        let text = format!("{BASE}\n[drive]\nhoming_method = {code}\n");
        let e = parse(&text).unwrap_err();
        let at = format!(
            "test.toml:{}",
            line_of(&text, &format!("homing_method = {code}"))
        );
        let msg = e.to_string();
        assert!(msg.contains(&at), "{msg}");
        assert!(
            msg.contains("35 and 37") && msg.contains("ctl home"),
            "{msg}"
        );
    }
}
