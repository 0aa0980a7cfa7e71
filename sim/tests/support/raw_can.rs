//! A raw CAN_RAW socket bound to one interface, for tests that watch the bus as it is (every
//! frame, from every node, with the kernel's receive time stamps) or put frames on it that no node
//! sent; and a capture of every frame on its own thread. Tests only: panics on OS errors.
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Open a CAN_RAW socket on `ifname` whose reads time out after `timeout_us` µs, with a 4 MiB
/// receive buffer (a test thread may be descheduled for a while in the emulated VM); panics with
/// the OS error on failure (tests only).
pub fn open(ifname: &str, timeout_us: libc::suseconds_t) -> libc::c_int {
    // SAFETY: plain socket/bind/setsockopt calls with valid, initialised arguments.
    unsafe {
        let fd = libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW);
        assert!(
            fd >= 0,
            "socket(AF_CAN): {}",
            std::io::Error::last_os_error()
        );
        let name = std::ffi::CString::new(ifname).unwrap();
        let idx = libc::if_nametoindex(name.as_ptr());
        assert!(idx > 0, "no interface {ifname}");
        let mut addr: libc::sockaddr_can = std::mem::zeroed();
        addr.can_family = libc::AF_CAN as libc::sa_family_t;
        addr.can_ifindex = idx as libc::c_int;
        let r = libc::bind(
            fd,
            &addr as *const libc::sockaddr_can as *const libc::sockaddr,
            std::mem::size_of::<libc::sockaddr_can>() as libc::socklen_t,
        );
        assert_eq!(r, 0, "bind: {}", std::io::Error::last_os_error());
        let tv = libc::timeval {
            tv_sec: 0,
            tv_usec: timeout_us,
        };
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVTIMEO,
            &tv as *const libc::timeval as *const libc::c_void,
            std::mem::size_of::<libc::timeval>() as libc::socklen_t,
        );
        let size: libc::c_int = 4 << 20;
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            &size as *const libc::c_int as *const libc::c_void,
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
        fd
    }
}

/// One standard frame as a raw socket saw it; `ts` is the kernel's receive time stamp, s.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub ts: f64,
    pub id: u32,
    pub len: usize,
    pub data: [u8; 8],
}

impl Frame {
    pub fn u16_at(&self, i: usize) -> u16 {
        u16::from_le_bytes([self.data[i], self.data[i + 1]])
    }
    pub fn i16_at(&self, i: usize) -> i16 {
        i16::from_le_bytes([self.data[i], self.data[i + 1]])
    }
    pub fn i32_at(&self, i: usize) -> i32 {
        i32::from_le_bytes([
            self.data[i],
            self.data[i + 1],
            self.data[i + 2],
            self.data[i + 3],
        ])
    }
    /// An RPDO1 (0x200 + node) that does anything but "Disable voltage, torque 0".
    pub fn active_rpdo(&self) -> bool {
        (0x201..=0x27F).contains(&self.id) && (self.u16_at(0) != 0 || self.i16_at(2) != 0)
    }
}

const SIOCGSTAMP: libc::c_ulong = 0x8906;

/// The next frame on `fd` with its receive time, or `None` when the read timed out.
pub fn read(fd: libc::c_int) -> Option<Frame> {
    let mut f: libc::can_frame = unsafe { std::mem::zeroed() };
    // SAFETY: reading at most one can_frame into a buffer of that size.
    let n = unsafe {
        libc::read(
            fd,
            &mut f as *mut libc::can_frame as *mut libc::c_void,
            std::mem::size_of::<libc::can_frame>(),
        )
    };
    if n != std::mem::size_of::<libc::can_frame>() as isize {
        return None;
    }
    let mut tv = libc::timeval {
        tv_sec: 0,
        tv_usec: 0,
    };
    // SAFETY: SIOCGSTAMP writes one timeval: the receive time of the frame just read.
    unsafe { libc::ioctl(fd, SIOCGSTAMP as _, &mut tv as *mut libc::timeval) };
    Some(Frame {
        ts: tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6,
        id: f.can_id & libc::CAN_SFF_MASK,
        len: usize::from(f.can_dlc).min(8),
        data: f.data,
    })
}

/// Send one standard frame of `data` (at most 8 bytes) as `id`.
pub fn write(fd: libc::c_int, id: u32, data: &[u8]) {
    let mut f: libc::can_frame = unsafe { std::mem::zeroed() };
    f.can_id = id;
    f.can_dlc = data.len() as u8;
    f.data[..data.len()].copy_from_slice(data);
    // SAFETY: writing one initialised can_frame.
    let n = unsafe {
        libc::write(
            fd,
            &f as *const libc::can_frame as *const libc::c_void,
            std::mem::size_of::<libc::can_frame>(),
        )
    };
    assert_eq!(n, std::mem::size_of::<libc::can_frame>() as isize);
}

/// Every frame on an interface, recorded by a raw socket on a thread of its own.
pub struct Capture {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<Frame>>>,
    frames: Arc<Mutex<Vec<Frame>>>,
}

impl Capture {
    pub fn start(ifname: &str) -> Self {
        let fd = open(ifname, 20_000);
        let stop = Arc::new(AtomicBool::new(false));
        let frames = Arc::new(Mutex::new(Vec::new()));
        let (s, fr) = (stop.clone(), frames.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                if let Some(f) = read(fd) {
                    fr.lock().unwrap().push(f);
                }
            }
            // SAFETY: closing our own descriptor.
            unsafe { libc::close(fd) };
            std::mem::take(&mut *fr.lock().unwrap())
        });
        Self {
            stop,
            thread: Some(thread),
            frames,
        }
    }

    /// Wait until `pred` holds for a frame seen so far; its index.
    pub fn wait_for(&self, timeout: Duration, pred: impl Fn(&Frame) -> bool) -> Option<usize> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Some(i) = self.frames.lock().unwrap().iter().position(&pred) {
                return Some(i);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// Every frame seen, after letting the last ones through the listener.
    pub fn finish(mut self) -> Vec<Frame> {
        std::thread::sleep(Duration::from_millis(200));
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
