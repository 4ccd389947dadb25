//! The README's table of parameter ranges is the one `sectio_core::ranges` defines, so the
//! docs cannot drift from what scenes, flags and widgets accept. After changing a range,
//! paste the table this test prints between the README's `<!-- ranges -->` markers.

#[test]
fn the_readme_lists_every_range_as_defined() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md");
    let readme = std::fs::read_to_string(&path).expect("README.md");
    let table = sectio_core::ranges::markdown_table();
    let start =
        readme.find("<!-- ranges -->").expect("the start marker") + "<!-- ranges -->\n".len();
    let end = readme.find("<!-- /ranges -->").expect("the end marker");
    assert_eq!(
        &readme[start..end],
        table,
        "the README's ranges differ from sectio_core::ranges; the table is:\n{table}"
    );
}
