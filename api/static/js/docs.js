// The /docs page's start-up: Swagger UI (vendored in vendor/swagger-ui/) on the service's own
// OpenAPI document. A file rather than the inline script FastAPI writes, so the page runs
// under the service's Content-Security-Policy (scripts from 'self' only) and offline.

/* global SwaggerUIBundle */
window.ui = SwaggerUIBundle({
  url: "/openapi.json",
  dom_id: "#swagger-ui",
  layout: "BaseLayout",
  deepLinking: true,
  showExtensions: true,
  showCommonExtensions: true,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
});
