// Typesets the equations of the docs with the vendored KaTeX (docs/assets/katex).
// pymdownx.arithmatex (generic mode) wraps each $...$ in <span class="arithmatex">\(...\)</span>
// and each $$...$$ in <div class="arithmatex">\[...\]</div>; only those elements are rendered,
// so a dollar sign anywhere else (shell examples, prices) stays as it is.
function dvrTypeset(root) {
  root.querySelectorAll(".arithmatex").forEach(function (el) {
    renderMathInElement(el, {
      delimiters: [
        { left: "\\(", right: "\\)", display: false },
        { left: "\\[", right: "\\]", display: true },
      ],
      throwOnError: false,  // a bad equation shows in red (.katex-error), the page still loads
    });
  });
}
if (typeof document$ !== "undefined") {
  document$.subscribe(function ({ body }) { dvrTypeset(body); });  // Material's page hook
} else {
  document.addEventListener("DOMContentLoaded", function () { dvrTypeset(document.body); });
}
