//! `incline devices`: the serial ports and HID accelerometers this machine
//! has, with what a station file needs to name them.

use anyhow::Result;

/// Runs `incline devices`.
pub fn run() -> Result<()> {
    let ports = incline_acquire::serial::list_ports();
    println!("Serial ports ({}):", ports.len());
    if ports.is_empty() {
        println!("  none (USB-serial adapters show up as /dev/ttyUSB*, /dev/ttyACM*; Bluetooth SPP as /dev/rfcomm*)");
    }
    for p in &ports {
        println!("  {}  {}", p.path, p.description);
        for l in &p.by_id {
            println!("    stable name: {l}");
        }
    }
    match incline_acquire::hid::list_hid_sensors() {
        Ok(list) => {
            println!("HID devices that may be accelerometers ({}):", list.len());
            if list.is_empty() {
                println!(
                    "  none (HID Sensor devices: usage page 0x20; /dev/hidraw* must be readable)"
                );
            }
            for d in list {
                println!(
                    "  hid = \"{:04x}:{:04x}{}\"  {}  {} (usage page {:#06x})",
                    d.vendor_id,
                    d.product_id,
                    d.serial.map(|s| format!(":{s}")).unwrap_or_default(),
                    d.product,
                    d.path,
                    d.usage_page
                );
            }
        }
        Err(e) => println!("HID devices: cannot enumerate ({e})"),
    }
    Ok(())
}
