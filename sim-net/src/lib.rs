//! The 802.11 broadcast medium model and its drivers (issue 3; not yet built).
