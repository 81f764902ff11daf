//! `onepix devices`: what is plugged in — DLP controllers on USB HID and DAQ serial ports.

use crate::cli::DevicesArgs;
use crate::error::CliError;
use anyhow::Context;

/// Run the verb.
pub fn run(args: &DevicesArgs) -> Result<(), CliError> {
    // No HID subsystem (a container, a machine without /dev/hidraw) is "nothing attached", with
    // the reason shown, not a failure.
    let (dlp, hid_note) = match onepix_hw::transport::list_devices() {
        Ok(list) => (
            list.into_iter()
                .filter(|d| d.driver.is_some())
                .collect::<Vec<_>>(),
            None,
        ),
        Err(e) => (Vec::new(), Some(format!("USB HID not available: {e}"))),
    };
    let ports = onepix_daq::list_ports();
    if args.json {
        let value = serde_json::json!({
            "dlp_controllers": dlp.iter().map(|d| serde_json::json!({
                "driver": d.driver, "vid": format!("{:04x}", d.vid), "pid": format!("{:04x}", d.pid),
                "path": d.path, "product": d.product, "serial": d.serial,
            })).collect::<Vec<_>>(),
            "daq_ports": ports.iter().map(|p| serde_json::json!({"path": p.path, "kind": p.kind})).collect::<Vec<_>>(),
            "notes": hid_note.iter().collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&value).context("JSON")?);
        return Ok(());
    }
    println!("DLP controllers (USB HID):");
    if dlp.is_empty() {
        println!(
            "  none{}",
            hid_note.map(|n| format!(" ({n})")).unwrap_or_default()
        );
    }
    for d in &dlp {
        println!(
            "  {} {:04x}:{:04x} {} {}",
            d.driver.unwrap_or("?"),
            d.vid,
            d.pid,
            d.path,
            d.product.as_deref().unwrap_or("")
        );
    }
    println!("DAQ serial ports:");
    if ports.is_empty() {
        println!("  none");
    }
    for p in &ports {
        println!("  {} ({})", p.path.display(), p.kind);
    }
    Ok(())
}
