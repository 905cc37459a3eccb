//! A zip written byte by byte, for archives no zip writer produces: central records that point
//! at a shared local entry, into another member's data, or at a local header under another name.

/// Where a stored local entry lies, and what a central record must repeat about it.
#[derive(Clone)]
pub struct Local {
    pub name: String,
    pub offset: u32,
    pub size: u32,
    pub crc: u32,
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                0xEDB8_8320 ^ (crc >> 1)
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Local entries first, then [`RawZip::finish`] with whichever central records the test wants.
#[derive(Default)]
pub struct RawZip {
    out: Vec<u8>,
}

impl RawZip {
    /// Appends a stored local header and its data.
    pub fn local(&mut self, name: &str, data: &[u8]) -> Local {
        let local = Local {
            name: name.into(),
            offset: self.out.len() as u32,
            size: data.len() as u32,
            crc: crc32(data),
        };
        self.header(&local);
        self.out.extend(data);
        local
    }

    /// Appends a local header for `name` whose `size` data bytes are whatever follows it (other
    /// headers included); the entry is known once those bytes are written ([`RawZip::entry`]).
    pub fn header_only(&mut self, name: &str, size: u32) -> u32 {
        let offset = self.out.len() as u32;
        let local = Local {
            name: name.into(),
            offset,
            size,
            crc: 0,
        };
        self.header(&local);
        offset
    }

    /// The entry of the header at `offset`, its CRC taken over the bytes now following it.
    pub fn entry(&self, offset: u32) -> Local {
        let at = offset as usize;
        let u16_at = |i: usize| u16::from_le_bytes([self.out[at + i], self.out[at + i + 1]]);
        let size = u32::from_le_bytes(self.out[at + 18..at + 22].try_into().unwrap());
        let name_len = u16_at(26) as usize;
        let data = at + 30 + name_len;
        Local {
            name: String::from_utf8(self.out[at + 30..data].to_vec()).unwrap(),
            offset,
            size,
            crc: crc32(&self.out[data..data + size as usize]),
        }
    }

    /// Appends raw bytes.
    pub fn bytes(&mut self, data: &[u8]) {
        self.out.extend(data);
    }

    fn header(&mut self, local: &Local) {
        let name = &local.name;
        let o = &mut self.out;
        o.extend(0x0403_4b50u32.to_le_bytes());
        // version needed, flags, method (stored), time, date
        for v in [20u16, 0, 0, 0, 0] {
            o.extend(v.to_le_bytes());
        }
        o.extend(local.crc.to_le_bytes());
        o.extend(local.size.to_le_bytes());
        o.extend(local.size.to_le_bytes());
        o.extend((name.len() as u16).to_le_bytes());
        o.extend(0u16.to_le_bytes());
        o.extend(name.as_bytes());
    }

    /// Writes one central record per entry (its `name` may differ from the local header's) and
    /// the end-of-directory record.
    pub fn finish(mut self, central: &[Local]) -> Vec<u8> {
        let start = self.out.len() as u32;
        let o = &mut self.out;
        for e in central {
            o.extend(0x0201_4b50u32.to_le_bytes());
            // version made by, version needed, flags, method, time, date
            for v in [20u16, 20, 0, 0, 0, 0] {
                o.extend(v.to_le_bytes());
            }
            o.extend(e.crc.to_le_bytes());
            o.extend(e.size.to_le_bytes());
            o.extend(e.size.to_le_bytes());
            o.extend((e.name.len() as u16).to_le_bytes());
            // extra and comment lengths, disk, internal attributes
            for v in [0u16, 0, 0, 0] {
                o.extend(v.to_le_bytes());
            }
            o.extend(0u32.to_le_bytes());
            o.extend(e.offset.to_le_bytes());
            o.extend(e.name.as_bytes());
        }
        let size = o.len() as u32 - start;
        o.extend(0x0605_4b50u32.to_le_bytes());
        o.extend([0u8; 4]);
        o.extend((central.len() as u16).to_le_bytes());
        o.extend((central.len() as u16).to_le_bytes());
        o.extend(size.to_le_bytes());
        o.extend(start.to_le_bytes());
        o.extend(0u16.to_le_bytes());
        self.out
    }
}
