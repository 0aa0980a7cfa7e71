//! A raw CAN_RAW socket bound to one interface, for tests that watch the bus as it is (every
//! frame, from every node), with a receive timeout.
#![allow(dead_code)]

/// Open a CAN_RAW socket on `ifname` whose reads time out after `timeout_us` µs; panics with the
/// OS error on failure (tests only).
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
        fd
    }
}
