//! `sqlx::migrate!()` embeds `migrations/` at compile time; without this line Cargo would not
//! rebuild when a migration is added, and the binary would silently miss it.
fn main() {
    println!("cargo:rerun-if-changed=migrations");
}
