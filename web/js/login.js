// The login page: POST /api/login with JSON, then go to the console.
const form = document.getElementById("login-form");
const errorBox = document.getElementById("login-error");

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  errorBox.textContent = "";
  const body = {
    username: document.getElementById("username").value,
    password: document.getElementById("password").value,
  };
  let res;
  try {
    res = await fetch("/api/login", {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify(body),
      credentials: "same-origin",
    });
  } catch (err) {
    errorBox.textContent = `The robot does not answer (${err.message}).`;
    return;
  }
  if (res.ok) {
    location.href = "/";
    return;
  }
  let reason = `${res.status} ${res.statusText}`;
  try {
    const j = await res.json();
    if (typeof j.detail === "string") reason = j.detail;
  } catch { /* not JSON */ }
  if (res.status === 401) reason = "Wrong user name or password.";
  if (res.status === 429) reason = `Too many attempts: ${reason}`;
  errorBox.textContent = reason;
});
