//! Owns the procedural urban scene generator (U-S4D stand-in): scene layout, dynamic
//! agents, analytic ray casting into ERP and pinhole images with depth and masks.
